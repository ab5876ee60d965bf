"""The README's Python example runs as written, and prints what it says."""

import re
import subprocess
import sys


def test_the_readme_example_runs(repository, tmp_path):
    readme = (repository / "README.md").read_text()
    section = readme[readme.index("## Python") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 10
    promised = re.search(r"It prints `([^`]*)`", section).group(1)
    # Run from a copy of the repository's layout: the scene at its path, the
    # picture written into the temporary folder.
    (tmp_path / "fixtures/scenes").mkdir(parents=True)
    (tmp_path / "fixtures/scenes/scene_000042").symlink_to(repository / "fixtures/scenes/scene_000042")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == promised
    assert (tmp_path / "depth-python.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
