"""The FastAPI app factory: `create_app(recognizer, settings)`.

With a recognizer given (``placerec serve`` builds one and shares it with gRPC) the app serves it;
with None, the app builds one in its lifespan (on a worker thread, so /healthz answers meanwhile and
/readyz says 503 until it is ready) and closes it at shutdown. Nothing is loaded at import time.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Iterable
from concurrent.futures import Executor, ThreadPoolExecutor
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI

from service.admission import WorkQueue
from service.auth import ApiKeys
from service.metrics import ServiceMetrics
from service.recognizer import Recognizer
from service.rest.access import AccessMiddleware
from service.rest.admission import AdmissionMiddleware
from service.rest.api_docs import STATIC_URL, static_files
from service.rest.api_docs import router as docs_router
from service.rest.authentication import AuthenticationMiddleware
from service.rest.body_limit import BodyLimitMiddleware
from service.rest.context import RestContext
from service.rest.openapi import install_openapi_limits
from service.rest.problems import install_problem_handlers
from service.rest.routes_frames import router as frames_router
from service.rest.routes_localize import router as localize_router
from service.rest.routes_maps import router as maps_router
from service.rest.routes_ops import router as ops_router
from service.rest.routes_points import router as points_router
from service.rest.routes_viewer import router as viewer_router
from service.settings import Settings

log = logging.getLogger(__name__)

DESCRIPTION = """RGB-D place recognition and relocalization (CSCPR).

Poses are 4x4 camera->map transforms (16 numbers, row-major), metres, OpenCV camera axes
(x right, y down, z forward). Scores are higher-is-better. Errors are RFC 9457
`application/problem+json` naming the field at fault. Send `Authorization: Bearer KEY` when the
server has API keys; `X-Request-ID` is echoed (or generated) and appears in the server log.
"""


def prepare_routes(routes: Iterable[object]) -> int:
    """Build now what FastAPI (0.137+) builds on the first request routed into an included router.

    That first request otherwise pays for every route of the router (73 ms for ours, measured in process
    at load average 4.5 on the 2-core host): the first localize or viewer read after a start. FastAPI has no public call for it, so
    this uses the routers' own builders where they exist (`effective_candidates`), and is a no-op on
    versions without them. Returns the number of included routers prepared.
    """
    prepared = 0
    for route in routes:
        build = getattr(route, "effective_candidates", None)
        if not callable(build):
            continue
        children = build()
        low_priority = getattr(route, "effective_low_priority_routes", None)
        if callable(low_priority):
            low_priority()
        prepared += 1 + prepare_routes(children)
    return prepared


def create_app(
    recognizer: Recognizer | None, settings: Settings, *, executor: Executor | None = None
) -> FastAPI:
    """The REST app over `recognizer` (or one it opens at start-up from `settings`).

    `executor` runs the recognizer's synchronous calls (pass the pool the gRPC server uses, so both
    transports share `settings.worker_threads` threads); None creates a pool of that many threads. At
    most `settings.work_queue_limit` REST calls run or wait for it (service.admission).
    """
    metrics = recognizer.metrics if recognizer is not None else ServiceMetrics()
    own_executor = None
    if executor is None:
        own_executor = executor = ThreadPoolExecutor(
            settings.worker_threads, thread_name_prefix="placerec-rest"
        )
    queue = WorkQueue(
        executor,
        settings.work_queue_limit,
        retry_after_s=settings.retry_after_s,
        transport="REST",
        work_deadline_s=settings.work_deadline_s,
    )
    ctx = RestContext(
        settings=settings,
        keys=ApiKeys.of_settings(settings),
        metrics=metrics,
        queue=queue,
        recognizer=recognizer,
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        prepare_routes(app.router.routes)
        if ctx.recognizer is None:
            try:
                ctx.recognizer = await anyio.to_thread.run_sync(lambda: Recognizer.open(settings, metrics))
                ctx.owns_recognizer = True
            except Exception as exc:  # reported by /readyz; the process keeps answering /healthz
                ctx.startup_error = f"the service could not start: {exc}"
                log.exception("recognizer failed to open")
        try:
            yield
        finally:
            if ctx.owns_recognizer and ctx.recognizer is not None:
                await anyio.to_thread.run_sync(ctx.recognizer.close)
            if own_executor is not None:
                own_executor.shutdown(wait=False, cancel_futures=True)

    from importlib.metadata import version

    app = FastAPI(
        title="placerec",
        version=version("placerec"),
        description=DESCRIPTION,
        lifespan=lifespan,
        # /docs is served from packaged assets (service/rest/api_docs.py), not from a CDN.
        docs_url=None,
        redoc_url=None,
    )
    app.state.ctx = ctx
    install_problem_handlers(app)
    app.include_router(ops_router)
    app.include_router(maps_router)
    app.include_router(frames_router)
    app.include_router(localize_router)
    app.include_router(points_router)
    # The map viewer, its reads, and /docs, with their packaged static files.
    app.include_router(viewer_router)
    app.include_router(docs_router)
    app.mount(STATIC_URL, static_files(), name="static")
    install_openapi_limits(app, settings)
    # Last added runs first: the access middleware sees (and ids) every response, the 401s and 413s
    # included; the key is checked before the body limit starts reading the body, and both before
    # a full work queue refuses the request.
    app.add_middleware(AdmissionMiddleware, queue_of=lambda: ctx.queue)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(AuthenticationMiddleware, keys=ctx.keys)
    app.add_middleware(AccessMiddleware, metrics=metrics)
    return app
