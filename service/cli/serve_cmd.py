"""``placerec serve``: the REST and gRPC servers over one recognizer and an embedded map store.

Every flag is also a ``PLACEREC_*`` environment variable (see service.settings); flags win. With port 0
a free port is chosen; the bound addresses are printed as the lines
``placerec: REST on http://HOST:PORT`` and ``placerec: gRPC on HOST:PORT`` (flushed), which is what
scripts and tests parse. SIGINT/SIGTERM stop both servers gracefully.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def _settings(**overrides: object):  # -> Settings
    from pydantic import ValidationError

    from service.settings import Settings

    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        raise typer.BadParameter(str(exc)) from exc


def configure_logging(level: str) -> None:
    """Log lines with the request id, to stderr."""
    import logging

    from service.rest.request_id import RequestIdLogFilter

    handler = logging.StreamHandler()
    handler.addFilter(RequestIdLogFilter())
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s [%(request_id)s] %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def bind_socket(host: str, port: int):  # -> socket.socket
    """A listening TCP socket on host:port (port 0: a free one), so the chosen port is known up front."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on sockets whose proto says TCP, and without it
    # every keep-alive response waits ~40 ms for the client's delayed ACK (Nagle).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host.strip("[]"), port))
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


async def run_servers(settings) -> None:  # settings: Settings
    """Open the recognizer, start gRPC and REST on it, print their addresses, serve until signalled."""
    import asyncio
    import signal
    import sys
    from concurrent.futures import ThreadPoolExecutor

    import uvicorn

    from service.recognizer import Recognizer
    from service.rest import create_app

    recognizer = await asyncio.to_thread(Recognizer.open, settings)
    executor = ThreadPoolExecutor(settings.worker_threads, thread_name_prefix="placerec-worker")
    grpc_server = None
    try:
        sock = bind_socket(settings.host, settings.http_port)
        app = create_app(recognizer, settings, executor=executor)
        config = uvicorn.Config(
            app,
            log_config=None,
            access_log=False,
            lifespan="on",
            timeout_graceful_shutdown=10,
            # h11 and asyncio named, not "auto": the limits and tests assume them, and an install with
            # httptools/uvloop present (e.g. the `cluster` extra pulls them) would otherwise switch.
            http="h11",
            loop="asyncio",
            h11_max_incomplete_event_size=64 * 1024,
            # The last bound under overload (the work queue refuses first): past it uvicorn answers 503.
            limit_concurrency=settings.http_limit_concurrency,
        )
        server = uvicorn.Server(config)
        if settings.enable_grpc:
            from service.grpc import serve as grpc_serve

            grpc_server = await grpc_serve(
                recognizer, settings, executor=executor, metrics=recognizer.metrics
            )
        host, port = sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in host else host
        print(f"placerec: REST on http://{shown}:{port}", flush=True)
        if grpc_server is not None:
            print(f"placerec: gRPC on {shown}:{grpc_server.port}", flush=True)
        sys.stdout.flush()
        # uvicorn re-raises the signal that stopped it once it has shut down; with these (restored)
        # handlers that re-raise is a no-op, so the cleanup below runs and the process exits with 0.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: None)
        await server.serve(sockets=[sock])
    finally:
        if grpc_server is not None:
            await grpc_server.stop(grace_s=5)
        executor.shutdown(wait=True, cancel_futures=True)
        await asyncio.to_thread(recognizer.close)


def serve(
    store: Annotated[
        Path | None, typer.Option(help="Map store folder [PLACEREC_STORE; ./placerec-store].")
    ] = None,
    host: Annotated[str | None, typer.Option(help="Interface to bind [PLACEREC_HOST; 127.0.0.1].")] = None,
    http_port: Annotated[
        int | None, typer.Option(help="REST port, 0 = free [PLACEREC_HTTP_PORT; 8000].")
    ] = None,
    grpc_port: Annotated[
        int | None, typer.Option(help="gRPC port, 0 = free [PLACEREC_GRPC_PORT; 50051].")
    ] = None,
    api_key_file: Annotated[
        Path | None, typer.Option(help="API keys, one `KEY SCOPE...` per line [PLACEREC_API_KEY_FILE].")
    ] = None,
    model_dir: Annotated[
        Path | None, typer.Option(help="Exported model folder [PLACEREC_MODEL_DIR; the shipped cpu model].")
    ] = None,
    threads: Annotated[
        int | None, typer.Option(help="ONNX Runtime threads per inference [PLACEREC_INTRA_OP_THREADS; 1].")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Recognizer worker threads [PLACEREC_WORKER_THREADS; 4].")
    ] = None,
    no_grpc: Annotated[bool, typer.Option("--no-grpc", help="Serve REST only.")] = False,
    engine: Annotated[
        str, typer.Option(help="plain (uvicorn + grpcio) or ray (Ray Serve, REST only; `cluster` extra).")
    ] = "plain",
    replicas: Annotated[int, typer.Option(min=1, help="--engine ray: replicas (autoscaling minimum).")] = 1,
    max_replicas: Annotated[
        int | None, typer.Option(min=1, help="--engine ray: autoscale up to this many replicas.")
    ] = None,
    address: Annotated[
        str | None, typer.Option(help="--engine ray: Ray cluster to join (e.g. auto); none starts one here.")
    ] = None,
    num_cpus: Annotated[
        int | None, typer.Option(min=1, help="--engine ray, local Ray: logical CPUs [all cores].")
    ] = None,
    replica_cpus: Annotated[float, typer.Option(min=0.0, help="--engine ray: CPUs per replica.")] = 1.0,
    object_store_mb: Annotated[
        int, typer.Option(min=80, help="--engine ray, local Ray: object store size, MiB.")
    ] = 128,
) -> None:
    """Serve the REST and gRPC APIs with an embedded map store (the README's main command)."""
    import asyncio

    from service.errors import ServiceError
    from service.runtime import ModelLoadError

    settings = _settings(
        store=store,
        host=host,
        http_port=http_port,
        grpc_port=grpc_port,
        api_key_file=api_key_file,
        model_dir=model_dir,
        intra_op_threads=threads,
        worker_threads=workers,
        enable_grpc=False if no_grpc else None,
    )
    configure_logging(settings.log_level)
    if settings.api_key_file is not None and not settings.api_key_file.is_file():
        typer.echo(f"placerec: API key file {settings.api_key_file} not found", err=True)
        raise typer.Exit(code=2)
    from service.auth import ApiKeys

    try:  # before the model loads: a key set-up that would serve the wrong people ends here
        ApiKeys.of_settings(settings)
    except ServiceError as exc:
        typer.echo(f"placerec: cannot start: {exc.message}", err=True)
        raise typer.Exit(code=2) from exc
    if engine not in ("plain", "ray"):
        raise typer.BadParameter("--engine must be plain or ray")
    try:
        if engine == "ray":  # imported only here: the plain engine never loads Ray
            from service.cluster.ray_session import RaySessionConfig
            from service.cluster.serve_engine import ServeEngineConfig, run

            run(
                settings,
                ServeEngineConfig(replicas=replicas, max_replicas=max_replicas, replica_cpus=replica_cpus),
                RaySessionConfig(address=address, num_cpus=num_cpus, object_store_mb=object_store_mb),
            )
        else:
            asyncio.run(run_servers(settings))
    except ImportError as exc:
        typer.echo(f"placerec: cannot start: {exc} (--engine ray needs the `cluster` extra)", err=True)
        raise typer.Exit(code=2) from exc
    except (ModelLoadError, ServiceError) as exc:
        typer.echo(f"placerec: cannot start: {exc}", err=True)
        raise typer.Exit(code=2) from exc
    except OSError as exc:  # a port in use, an unwritable store folder...
        typer.echo(f"placerec: cannot start: {exc}", err=True)
        raise typer.Exit(code=2) from exc
    except KeyboardInterrupt:
        pass
