"""Helpers of the tests that build a page as ``panel serve app`` does, without a server."""

from __future__ import annotations

import app.components.dashboard as dashboard_module

__all__ = ["Request", "record_dashboards"]


class Request:
    """What a session's request offers the page (no ``?s=`` link, a local client)."""

    arguments: dict = {}
    headers: dict = {}
    cookies: dict = {}
    remote_ip = "127.0.0.1"
    protocol, host, uri, path = "http", "127.0.0.1", "/app", "/app"


def record_dashboards(monkeypatch) -> list:
    """The Dashboard of every page ``create_app`` builds from now on, in order."""
    built = []
    real = dashboard_module.create_app

    def recording(*args, **kwargs):
        template = real(*args, **kwargs)
        built.append(template.dashboard)
        return template

    monkeypatch.setattr(dashboard_module, "create_app", recording)
    return built
