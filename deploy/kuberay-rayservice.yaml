# placerec on Kubernetes with KubeRay (a RayService: Ray Serve's REST app, 2+ replicas, autoscaling to 6).
#   docker build -f docker/Dockerfile -t placerec . && docker build -f deploy/Dockerfile.cluster -t placerec-cluster deploy
#   kubectl create secret generic placerec-keys --from-file=keys=./placerec_keys    # `KEY SCOPE...` lines
#   kubectl apply -f deploy/kuberay-rayservice.yaml
# Needs the KubeRay operator and a ReadWriteMany volume class whose file system keeps POSIX locks across
# nodes (NFSv4, CephFS): every replica opens the maps from that folder, and the store's per-map writer
# lock (flock on writer.lock) is what keeps one writer per map (docs/scaling.md). gRPC is not served by
# this engine; run the plain image (`placerec serve`) for gRPC clients.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: placerec-store
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: placerec
spec:
  serveConfigV2: |
    proxy_location: EveryNode
    http_options:
      host: 0.0.0.0
      port: 8000
    applications:
      - name: placerec
        route_prefix: /
        import_path: service.cluster.serve_engine:app
        args:
          replicas: "2"
          max_replicas: "6"
          replica_cpus: "1"
  rayClusterConfig:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        # The head runs the Serve controller and a proxy, no replicas.
        num-cpus: "0"
      template:
        spec:
          containers:
            - name: ray-head
              image: placerec-cluster:latest
              env: &placerec-env
                - {name: PLACEREC_STORE, value: /data}
                - {name: PLACEREC_MODEL_DIR, value: /opt/placerec/model}
                - {name: PLACEREC_AUTH, value: required}
                - {name: PLACEREC_API_KEY_FILE, value: /run/secrets/placerec/keys}
                - {name: PLACEREC_WORKER_THREADS, value: "2"}
                - {name: PLACEREC_REFRESH_INTERVAL_S, value: "2"}
                - {name: OMP_NUM_THREADS, value: "1"}
              ports:
                - {containerPort: 6379, name: gcs}
                - {containerPort: 8000, name: serve}
              resources:
                requests: {cpu: "1", memory: 2Gi}
                limits: {cpu: "2", memory: 4Gi}
              volumeMounts: &placerec-mounts
                - {name: store, mountPath: /data}
                - {name: keys, mountPath: /run/secrets/placerec, readOnly: true}
          volumes: &placerec-volumes
            - name: store
              persistentVolumeClaim: {claimName: placerec-store}
            - name: keys
              secret: {secretName: placerec-keys}
    workerGroupSpecs:
      - groupName: replicas
        replicas: 2
        minReplicas: 1
        maxReplicas: 3
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: placerec-cluster:latest
                env: *placerec-env
                # 2 CPUs: two replicas of 1 CPU each (docs/scaling.md, "Replicas per node").
                resources:
                  requests: {cpu: "2", memory: 4Gi}
                  limits: {cpu: "2", memory: 4Gi}
                volumeMounts: *placerec-mounts
            volumes: *placerec-volumes
