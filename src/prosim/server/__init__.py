"""The web editor and the action-tag QA tool: ``prosim serve`` (FastAPI + a static page).

See :mod:`prosim.server.app` for the routes and limits.
"""

from prosim.server.app import QAStore, ServerConfig, Verdict, create_app, scene_json

__all__ = ["QAStore", "ServerConfig", "Verdict", "create_app", "scene_json"]
