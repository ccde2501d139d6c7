"""`/docs` from the station itself: Swagger UI's assets are vendored, so the page renders offline.

FastAPI's default page loads Swagger UI from a CDN, and a station on a lab network without internet
showed a blank page. The assets in `app/static/swagger-ui/` are swagger-ui-dist (its VERSION file
names the release; Apache-2.0, LICENSE and NOTICE beside them); nothing here fetches from outside.
`/redoc` (ReDoc also comes from a CDN) now leads to `/docs`.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

ASSETS = Path(__file__).resolve().parents[1] / "static" / "swagger-ui"
ASSETS_URL = "/static/swagger-ui"


def add_offline_docs(app: FastAPI) -> None:
    """Serve `/docs` with local assets; the app must be built with `docs_url=None, redoc_url=None`."""
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS), name="swagger-ui")
    title = f"{app.title} - API"

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title=title,
                                   swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{ASSETS_URL}/favicon-32x32.png",
                                   oauth2_redirect_url="/docs/oauth2-redirect")

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> RedirectResponse:
        return RedirectResponse("/docs")
