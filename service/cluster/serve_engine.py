"""`placerec serve --engine ray`: the REST app of `service.rest.create_app`, each Ray Serve replica one
recognizer over the shared map store.

Every replica builds the very app the plain engine serves (same routes, OpenAPI document, problem+json
errors, API keys, admission limits) in its own process and opens its own `Recognizer` in the app's
lifespan, so Serve only marks it healthy once model and maps are loaded. Ray Serve's HTTP proxy spreads
requests over the replicas; each response names its replica in ``X-Placerec-Replica``.

Maps are shared through the store folder (a shared file system on a cluster): writes to one map are
serialised across replicas by the store's writer lock (index/locks.py, one writer per map at a time;
a writer that waits longer than `map_lock_timeout_s` gets 409 "map busy"), and every replica's map
refresher picks up other replicas' commits within `refresh_interval_s` (a reader sees the old version or
the new one, never part of a commit: a version becomes visible with its manifest). gRPC is not carried
(docs/scaling.md says why): gRPC clients use the plain engine.
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
from dataclasses import dataclass

from service.cluster.ray_session import RaySessionConfig, start_ray, stop_ray

#: The response header naming the Serve replica that answered.
REPLICA_HEADER = "X-Placerec-Replica"
APP_NAME = "placerec"


@dataclass(frozen=True)
class ServeEngineConfig:
    """The Serve deployment: `replicas` (the minimum when autoscaling), `max_replicas` (> replicas turns
    on Serve's autoscaler), `replica_cpus` reserved per replica, `max_ongoing_requests` per replica."""

    replicas: int = 1
    max_replicas: int | None = None
    replica_cpus: float = 1.0
    max_ongoing_requests: int = 16
    # Requests a replica should have in flight before the autoscaler adds one.
    target_ongoing_requests: float = 2.0

    def deployment_options(self) -> dict[str, object]:
        options: dict[str, object] = {
            "ray_actor_options": {"num_cpus": self.replica_cpus},
            "max_ongoing_requests": self.max_ongoing_requests,
        }
        if self.max_replicas is not None and self.max_replicas > self.replicas:
            options["autoscaling_config"] = {
                "min_replicas": self.replicas,
                "max_replicas": self.max_replicas,
                "target_ongoing_requests": self.target_ongoing_requests,
            }
        else:
            options["num_replicas"] = self.replicas
        return options


class ReplicaHeader:
    """ASGI middleware: ``X-Placerec-Replica: <replica id>`` on every HTTP response."""

    def __init__(self, app, replica_id: str) -> None:  # app: ASGIApp
        self.app = app
        self.value = replica_id.encode()

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_named(message) -> None:
            if message["type"] == "http.response.start":
                message = {
                    **message,
                    "headers": [*message.get("headers", []), (b"x-placerec-replica", self.value)],
                }
            await send(message)

        await self.app(scope, receive, send_named)


def build_deployment(settings, engine: ServeEngineConfig):  # -> ray.serve Application
    """The bound Serve application: `engine.replicas` replicas of the REST app over `settings`."""
    from ray import serve

    @serve.ingress()
    class PlacerecReplica:
        """One replica: the REST app and its recognizer, built in the replica's process."""

        def __init__(self, settings) -> None:
            self._settings = settings

        def __serve_build_asgi_app__(self):
            from service.cli.serve_cmd import configure_logging
            from service.rest import create_app

            configure_logging(self._settings.log_level)
            replica_id = serve.get_replica_context().replica_id.unique_id
            return ReplicaHeader(create_app(None, self._settings), replica_id)

    deployment = serve.deployment(name="PlacerecREST", **engine.deployment_options())(PlacerecReplica)
    return deployment.bind(settings)


def free_port(host: str) -> int:
    """A port free on `host` now (Serve's proxy binds its own socket, so it cannot be handed one)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host.strip("[]"), 0))
        return int(sock.getsockname()[1])


def run(settings, engine: ServeEngineConfig, session: RaySessionConfig) -> None:
    """Start (or join) Ray, deploy, print ``placerec: REST on http://HOST:PORT``, serve until SIGINT or
    SIGTERM, then remove the application (and stop a local cluster)."""
    from ray import serve

    port = settings.http_port or free_port(settings.host)
    start_ray(session)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        serve.start(
            http_options={"host": settings.host, "port": port}, logging_config={"log_level": "WARNING"}
        )
        serve.run(build_deployment(settings, engine), name=APP_NAME, route_prefix="/", blocking=False)
        shown = f"[{settings.host}]" if ":" in settings.host else settings.host
        print(f"placerec: REST on http://{shown}:{port}", flush=True)
        print(
            f"placerec: Ray Serve, {engine.replicas} replica(s), Ray at {session.address or 'local'}",
            flush=True,
        )
        while not stop.wait(1.0):
            pass
    finally:
        try:
            serve.delete(APP_NAME)
            if session.local:
                serve.shutdown()
        except Exception:  # noqa: BLE001 - a failed start must surface its own error, not this one
            logging.getLogger(__name__).exception("removing the Serve application failed")
        finally:
            stop_ray()


def app(args: dict[str, str]):  # -> ray.serve Application
    """The application builder for a Serve config file (``import_path: service.cluster.serve_engine:app``,
    e.g. KubeRay's serveConfigV2): settings from the ``PLACEREC_*`` environment of the process that
    builds it, the deployment from `args` (replicas, max_replicas, replica_cpus; strings are fine)."""
    from service.settings import Settings

    def number(key: str, kind):
        return kind(args[key]) if key in args and args[key] not in (None, "") else None

    cpus = number("replica_cpus", float)
    engine = ServeEngineConfig(
        replicas=number("replicas", int) or 1,
        max_replicas=number("max_replicas", int),
        replica_cpus=1.0 if cpus is None else cpus,
    )
    return build_deployment(Settings(), engine)
