# docker compose -f docker/compose.yaml up --build
# REST on http://localhost:8000 (docs at /docs), gRPC on localhost:50051; maps persist in the
# "placerec-store" volume. To require API keys, mount a key file and point PLACEREC_API_KEY_FILE at it.
services:
  placerec:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: placerec:latest
    ports:
      - "8000:8000"
      - "50051:50051"
    volumes:
      - placerec-store:/data
    environment:
      PLACEREC_STORE: /data
      PLACEREC_WORKER_THREADS: "4"
      # PLACEREC_API_KEY_FILE: /run/secrets/placerec_keys
    restart: unless-stopped
    stop_grace_period: 30s

volumes:
  placerec-store: {}
