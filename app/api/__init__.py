"""Thin FastAPI routers over app.db (records) and app.study (the protocol engine)."""
