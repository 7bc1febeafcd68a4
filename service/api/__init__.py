"""The HTTP inference service: ``create_app`` builds the FastAPI app that ``part-serve`` runs."""

from service.api.app import create_app

__all__ = ["create_app"]
