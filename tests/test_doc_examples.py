"""Every ```python example of README.md and docs/*.md runs as a script (issue 18, item 7).

Each block is saved to its own file in an empty directory and run there in a fresh interpreter,
as a reader would save and run it; the files it writes stay in that directory. A block that
needs a guard (``if __name__ == "__main__":`` for Dask's spawned workers) fails here without
it, as it does for the reader.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```", re.MULTILINE | re.DOTALL)


def examples() -> list[tuple[str, int, str]]:
    """(file relative to the repository, block number from 1, code) of every Python block."""
    out = []
    for path in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for k, match in enumerate(FENCE.finditer(path.read_text()), start=1):
            out.append((str(path.relative_to(REPO)), k, match.group(1)))
    return out


EXAMPLES = examples()


def test_the_documentation_has_examples_to_run():
    files = {name for name, _, _ in EXAMPLES}
    assert {"README.md", "docs/SWEEPS.md"} <= files, files


@pytest.mark.parametrize(("name", "number", "code"), EXAMPLES,
                         ids=[f"{name}-{number}" for name, number, _ in EXAMPLES])
def test_example_runs_as_a_script(tmp_path, name, number, code):
    script = tmp_path / f"example_{number}.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # this checkout's engine, from any directory
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{name} block {number} failed:\n{done.stderr[-3000:]}"
