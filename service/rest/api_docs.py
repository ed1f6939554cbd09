"""`/docs`: Swagger UI over the app's OpenAPI, from the assets packaged in `static/swagger-ui/`.

FastAPI's default page loads Swagger UI from a CDN, which renders blank on a network without internet
(a robot fleet's, an air-gapped venue's); these assets ship with the package instead. ReDoc is not
offered: it would add a 2.3 MB bundle for a second rendering of the same document.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC_DIR = Path(__file__).resolve().parent / "static"
STATIC_URL = "/static"
_ASSETS = f"{STATIC_URL}/swagger-ui"

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """The packaged static files (the viewer and Swagger UI), to mount at `STATIC_URL`."""
    return StaticFiles(directory=STATIC_DIR)


@router.get("/docs", response_class=HTMLResponse)
async def swagger_ui(request: Request) -> HTMLResponse:
    """Swagger UI for /openapi.json, every asset from this server."""
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url,
        title=f"{request.app.title} - API",
        swagger_js_url=f"{_ASSETS}/swagger-ui-bundle.js",
        swagger_css_url=f"{_ASSETS}/swagger-ui.css",
        swagger_favicon_url=f"{_ASSETS}/favicon-32x32.png",
        # No badge fetched from the public validator service.
        swagger_ui_parameters={"validatorUrl": None},
    )
