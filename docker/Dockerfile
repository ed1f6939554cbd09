# placerec service image: CPU only, serving extras only (no torch), non-root, store on a volume.
#   docker build -f docker/Dockerfile -t placerec .        (from the repository root)
#   docker run -p 8000:8000 -p 50051:50051 -v placerec-store:/data \
#     -v "$PWD/keys:/run/secrets/placerec_keys:ro" -e PLACEREC_API_KEY_FILE=/run/secrets/placerec_keys placerec
# The image binds 0.0.0.0 and so fails closed: it refuses to start without API keys (a key file with
# `KEY SCOPE...` lines, docs/operations.md), unless told `-e PLACEREC_AUTH=off` for a trusted network.
# The shipped model (model/weights/cpu_fast, service.settings.SHIPPED_MODEL) is copied to /opt/placerec/model; mount another model folder
# there (or set PLACEREC_MODEL_DIR) to serve a different one.

FROM python:3.11-slim AS build
# A C compiler in the build stage only: setup.py builds the optional model.geometry._fastgeom and
# _fastcloud kernels (FPS, kNN, normals, back-projection), which the final stage then carries as
# compiled modules without the compiler.
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY service ./service
COPY model ./model
COPY index ./index
COPY proto ./proto
RUN pip install --no-cache-dir --prefix=/install ".[serve]"

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin placerec \
    && mkdir -p /data /opt/placerec \
    && chown placerec:placerec /data
COPY --from=build /install /usr/local
COPY model/weights/cpu_fast /opt/placerec/model
ENV PLACEREC_STORE=/data \
    PLACEREC_MODEL_DIR=/opt/placerec/model \
    PLACEREC_HOST=0.0.0.0 \
    PLACEREC_HTTP_PORT=8000 \
    PLACEREC_GRPC_PORT=50051 \
    PLACEREC_AUTH=required \
    OMP_NUM_THREADS=1 \
    PYTHONUNBUFFERED=1
USER placerec
WORKDIR /home/placerec
VOLUME ["/data"]
EXPOSE 8000 50051
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ['PLACEREC_HTTP_PORT'] + '/readyz', timeout=4)"]
CMD ["placerec", "serve"]
