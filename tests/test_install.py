"""A fresh machine gets the CPU build of torch from the project's own install files.

This machine's pip configuration (a global find-links with torch-2.13.0+cpu on disk) must not be
what makes `make setup` pick the CPU build. The PyTorch CPU index cannot be reached from here, so
the test stands up two local indexes in its place: an "ordinary" one with only the plain
``torch-2.13.0`` (what PyPI serves: the multi-GB CUDA build) and a "CPU" one with
``torch-2.13.0+cpu``. It then runs the Makefile's own torch install command (taken from
``make -n``, with TORCH_INDEX pointed at the local CPU index) as ``pip install --dry-run --report``
with PIP_CONFIG_FILE=/dev/null and no find-links, as on a fresh machine.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
TORCH = "2.13.0"


def _wheel(index: Path, version: str) -> None:
    """A minimal wheel of ``torch`` at ``version`` in a PEP 503 simple index at ``index``."""
    d = index / "torch"
    d.mkdir(parents=True, exist_ok=True)
    dist = f"torch-{version}.dist-info"
    name = f"torch-{version}-py3-none-any.whl"
    (d / "index.html").write_text(f'<!DOCTYPE html><html><body><a href="{name}">{name}</a></body></html>\n')
    with zipfile.ZipFile(d / name, "w") as z:
        z.writestr(f"{dist}/METADATA", f"Metadata-Version: 2.1\nName: torch\nVersion: {version}\n")
        z.writestr(f"{dist}/WHEEL", "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n")
        z.writestr(f"{dist}/RECORD", "")


def _makefile_torch_command(cpu_index: str) -> list[str]:
    """The Makefile's torch install line, as `make -n` prints it for a venv that does not exist yet."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(
        ["make", "-n", "-B", "setup", "VENV=/nonexistent-venv", f"TORCH_INDEX={cpu_index}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    (line,) = [ln for ln in out.splitlines() if re.search(r"\binstall\b.*\btorch$", ln)]
    args = shlex.split(line)
    i = args.index("install")
    assert args[:i] == ["/nonexistent-venv/bin/python", "-m", "pip"], line
    return args[i + 1 :]


def _fresh_machine_env(tmp_path: Path, ordinary_index: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    env.update(
        PIP_CONFIG_FILE=os.devnull,  # no global, user or site pip configuration (no find-links, no extra index)
        PIP_INDEX_URL=ordinary_index,
        PIP_DISABLE_PIP_VERSION_CHECK="1",
        HOME=str(tmp_path),
    )
    return env


def _dry_run(args: list[str], env: dict[str, str], report: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--report", str(report), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120, check=False)


@pytest.fixture
def indexes(tmp_path: Path) -> tuple[str, str]:
    ordinary, cpu = tmp_path / "ordinary", tmp_path / "cpu"
    _wheel(ordinary, TORCH)
    _wheel(cpu, f"{TORCH}+cpu")
    return ordinary.as_uri(), cpu.as_uri()


def test_make_setup_takes_the_cpu_torch_on_a_fresh_machine(tmp_path: Path, indexes: tuple[str, str]) -> None:
    ordinary, cpu = indexes
    args = _makefile_torch_command(cpu)
    assert "--retries" in args and "--timeout" in args, "an unreachable index must not stall the setup"
    report = tmp_path / "report.json"
    r = _dry_run(args, _fresh_machine_env(tmp_path, ordinary), report)
    assert r.returncode == 0, r.stderr
    (item,) = json.loads(report.read_text())["install"]
    assert item["metadata"]["name"] == "torch"
    assert item["metadata"]["version"] == f"{TORCH}+cpu", "the CPU build, from the CPU index"


def test_without_the_cpu_index_the_constraints_refuse_the_cuda_build(tmp_path: Path, indexes: tuple[str, str]) -> None:
    """What the constraints alone guarantee: pip fails rather than install the plain (CUDA) torch."""
    ordinary, _cpu = indexes
    report = tmp_path / "report.json"
    r = _dry_run(["--no-deps", "-c", "constraints.txt", "torch"], _fresh_machine_env(tmp_path, ordinary), report)
    assert r.returncode != 0 and "torch" in r.stderr
    assert not report.exists() or json.loads(report.read_text())["install"] == []


def test_every_install_path_names_the_cpu_index() -> None:
    constraints = (ROOT / "constraints.txt").read_text().splitlines()
    assert f"torch=={TORCH}+cpu" in constraints
    makefile = (ROOT / "Makefile").read_text()
    (index,) = re.findall(r"^TORCH_INDEX \?= (\S+)$", makefile, re.M)
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    dockerfile = compose["services"]["app"]["build"]["dockerfile_inline"]
    assert f"--extra-index-url {index}" in dockerfile and "-c constraints.txt" in dockerfile
