# docker compose -f docker/compose.yaml up --build
# REST on http://localhost:8000 (docs at /docs), gRPC on localhost:50051; maps persist in the
# "placerec-store" volume. The image requires API keys: put `KEY SCOPE...` lines into docker/placerec_keys
# (e.g. `$(openssl rand -hex 16) admin`), or replace the key file by PLACEREC_AUTH: "off" on a trusted
# network.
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
      PLACEREC_API_KEY_FILE: /run/secrets/placerec_keys
    secrets:
      - placerec_keys
    restart: unless-stopped
    stop_grace_period: 30s

secrets:
  placerec_keys:
    file: ./placerec_keys

volumes:
  placerec-store: {}
