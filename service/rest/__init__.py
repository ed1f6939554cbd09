"""The REST transport (FastAPI): `create_app(recognizer, settings)`."""

from service.rest.app import create_app

__all__ = ["create_app"]
