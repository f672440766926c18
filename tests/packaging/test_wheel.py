"""A wheel of the project, installed in a fresh venv, serves the page with its CSS and presets.

The venv sees the dependencies of the interpreter running the tests (a .pth line naming its
site-packages) but not the editable install: a plain path line in a .pth file does not run the
editable finder's .pth, and every command runs from a temporary directory outside the checkout.
Offline: ``pip wheel --no-deps --no-build-isolation`` with the test extra's setuptools.
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import urllib.request
import venv
from pathlib import Path

import pytest
from _servers import free_port, start_server, stop_server, wait_for_port

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / "assets"
#: s: a kernel variant the suite has not compiled yet is compiled by the server before it answers
SERVE_TIMEOUT = 900.0
#: every file the app reads from assets/ at run time (the README's pictures stay out)
ASSET_GLOBS = ("*.css", "*.json", "presets/*.json")
#: the children's environment: a PYTHONPATH naming the checkout would shadow the install
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _asset_files() -> list[str]:
    return sorted(str(p.relative_to(ASSETS)) for g in ASSET_GLOBS for p in ASSETS.glob(g))


def _modules(root: Path, package: str) -> set[str]:
    return {str(p.relative_to(root)) for p in (root / package).rglob("*.py")
            if "__pycache__" not in p.parts}


def _run(cmd, cwd: Path, timeout: float = 600) -> str:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=ENV)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.fixture(scope="module")
def installed():
    """Build the wheel from a copy of the sources and install it into a fresh venv."""
    # Its own temporary directory: pytest prunes old basetemps of concurrent runs.
    with tempfile.TemporaryDirectory(prefix="ace-wheel-") as name:
        yield _install(Path(name))


def _install(tmp: Path) -> dict:
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    for name in ("engine", "app", "assets"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
          "--no-index", "-q", "-w", dist, src], cwd=tmp)
    (wheel,) = dist.glob("*.whl")

    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=tmp).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
          "--target", site, wheel], cwd=tmp)
    _reuse_numba_cache(site)
    return {"tmp": tmp, "python": python, "site": site, "wheel": wheel}


def _reuse_numba_cache(site: Path) -> None:
    """Give the installed engine the kernels the suite has compiled already (numba's cache
    beside each source, valid while the source's mtime and size match): the served page then
    loads them instead of compiling every variant once more. A compile from nothing is
    tests/app/test_warm.py's and tests/security/test_engine_inputs.py's to check."""
    for cached in (REPO / "engine").rglob("__pycache__/*.nb[ic]"):
        target = site / cached.relative_to(REPO)
        if target.parent.parent.is_dir():
            target.parent.mkdir(exist_ok=True)
            shutil.copy2(cached, target)
    for source in (REPO / "engine").rglob("*.py"):
        target = site / source.relative_to(REPO)
        if target.is_file() and target.read_bytes() == source.read_bytes():
            stat = source.stat()
            os.utime(target, ns=(stat.st_atime_ns, stat.st_mtime_ns))


def test_wheel_holds_every_module_and_asset(installed):
    site = installed["site"]
    for package in ("engine", "app"):
        missing = _modules(REPO, package) - _modules(site, package)
        assert not missing, f"not in the wheel (list their package in pyproject): {missing}"
    held = sorted(str(p.relative_to(site / "app" / "_assets"))
                  for p in (site / "app" / "_assets").rglob("*") if p.is_file())
    assert held == _asset_files()
    assert _asset_files(), "assets/ holds no css/json: the globs above are stale"


def test_installed_app_reads_its_assets_from_the_install(installed):
    probe = (
        "import json, app, engine, app.components.widgets as w, app.state.presets as p,"
        " app.state.stories as s\n"
        "print(json.dumps({'app': app.__file__, 'engine': engine.__file__,"
        " 'assets': str(w.ASSETS), 'css': w.CSS, 'presets': sorted(p.load_presets()),"
        " 'stories': sorted(s.load_stories())}))\n")
    out = json.loads(_run([installed["python"], "-c", probe], cwd=installed["tmp"]))
    site = installed["site"]
    for name in ("app", "engine"):
        assert Path(out[name]).is_relative_to(site), out[name]
    assert Path(out["assets"]) == site / "app" / "_assets"
    assert out["css"] == (ASSETS / "style.css").read_text()
    json_keys = {json.loads(f.read_text())["key"] for f in (ASSETS / "presets").glob("*.json")}
    assert json_keys and json_keys <= set(out["presets"])
    assert out["stories"] == sorted(json.loads((ASSETS / "stories.json").read_text())["stories"])


def _strings(obj) -> set[str]:
    """Every string in a JSON document (a button's label, a select's options ...)."""
    if isinstance(obj, str):
        return {obj}
    values = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else ()
    return set().union(*(_strings(v) for v in values))


def test_served_page_has_its_css_and_presets(installed, monkeypatch):
    from bokeh.client import connection, pull_session
    from bokeh.protocol.messages.pull_doc_reply import pull_doc_reply

    app_dir = installed["site"] / "app"
    port = free_port()
    origin = f"127.0.0.1:{port}"
    cmd = [installed["python"], "-m", "panel", "serve", app_dir, "--port", port, "--address",
           "127.0.0.1", "--allow-websocket-origin", origin, "--static-dirs",
           f"assets={app_dir / '_assets'}"]
    proc = start_server(cmd, cwd=installed["tmp"], env=ENV)
    failure = None
    try:
        wait_for_port(port, timeout=SERVE_TIMEOUT, proc=proc, poll=0.5)
        base = f"http://{origin}"
        # the first answer may wait for the server's warm-up (a compile) on its event loop
        with urllib.request.urlopen(f"{base}/assets/style.css", timeout=SERVE_TIMEOUT) as r:
            assert r.read().decode() == (ASSETS / "style.css").read_text()
        with urllib.request.urlopen(f"{base}/app", timeout=SERVE_TIMEOUT) as r:
            page = r.read().decode()
        assert "--ace-muted" in page, "style.css is not inlined in the page"
        # The server refuses a websocket without an Origin header; Bokeh's client sends none.
        monkeypatch.setattr(connection, "HTTPRequest", functools.partial(
            connection.HTTPRequest, headers={"Origin": base}))
        # The document's JSON as the server sends it: the app's own models need no decoding.
        pulled = []
        monkeypatch.setattr(pull_doc_reply, "push_to_document",
                            lambda reply, _doc: pulled.append(reply.content["doc"]))
        # on a thread of its own: Bokeh's client runs an event loop, and the main thread has
        # Playwright's running when the browser tests ran before in the same pytest process
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            pool.submit(lambda: pull_session(url=f"{base}/app").close()).result(SERVE_TIMEOUT)
        shown = _strings(pulled)
        labels = {json.loads(f.read_text())["label"] for f in (ASSETS / "presets").glob("*.json")}
        stories = json.loads((ASSETS / "stories.json").read_text())["stories"]
        assert labels <= shown, f"JSON presets not on the page: {labels - shown}"
        titles = {s["title"] for s in stories.values()}
        assert titles <= shown, f"stories not on the page: {titles - shown}"
    except (Exception, pytest.fail.Exception) as exc:
        failure = exc  # reported with the server's log
    finally:
        out = stop_server(proc, timeout=30)
    assert failure is None, f"{failure!r}\n--- server log ---\n{out[-4000:]}"
    assert "Traceback" not in out, out[-4000:]
