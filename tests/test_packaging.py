"""The package as a user installs it: a wheel built from the checkout, installed outside it, runs a job
with the configs it ships (configs/ -> stp.configs, read through importlib.resources)."""

import os
import shutil
import site
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from setuptools import find_packages

from conftest import write_toy_video  # tests/ is on sys.path (pytest rootdir)

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_lists_every_package():
    """pyproject.toml lists the packages (configs/ is mapped in as stp.configs); a new package must join the list."""
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    found = find_packages(str(ROOT), include=["stp*", "maskvit*", "eval*"])
    assert sorted(listed) == sorted([*found, "stp.configs"]), "update [tool.setuptools] packages in pyproject.toml"


def test_constraints_pin_what_the_ranges_allow():
    """Every dependency of pyproject.toml is pinned in .ci/constraints.txt at a version inside its range."""
    from packaging.requirements import Requirement

    pins = {}
    for line in (ROOT / ".ci" / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            pins[name.lower().replace("_", "-")] = version
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for text in [*project["dependencies"], *(d for extra in project["optional-dependencies"].values() for d in extra)]:
        requirement = Requirement(text)
        name = requirement.name.lower().replace("_", "-")
        assert name in pins, f"{name} is not pinned in .ci/constraints.txt"
        assert requirement.specifier.contains(pins[name]), (name, pins[name], str(requirement.specifier))


@pytest.mark.slow
def test_wheel_installed_outside_the_checkout_runs_pretrain(tmp_path):
    # Build from a copy of what the wheel is made of, so the checkout gets no build/ or egg-info.
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, source / name)
    for name in ("stp", "eval", "maskvit", "configs"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = lambda *cmd, **kw: subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600, **kw)
    built = run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path / "dist"), str(source))
    assert built.returncode == 0, built.stderr[-3000:]
    wheel = next((tmp_path / "dist").glob("stp_toolkit-*.whl"))

    # A fresh venv that reuses this interpreter's installed stack (a .pth to its site-packages; the
    # editable install's own .pth there is not processed), so nothing is downloaded twice.
    venv = tmp_path / "venv"
    assert run(sys.executable, "-m", "venv", "--without-pip", str(venv)).returncode == 0
    python = venv / "bin" / "python"
    purelib = run(str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").stdout.strip()
    Path(purelib, "_project_stack.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    installed = run(str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel))
    assert installed.returncode == 0, installed.stderr[-3000:]

    where = run(str(python), "-c", "import stp, stp.config; print(stp.__file__); print(stp.config.config_root())")
    module, configs = where.stdout.split()
    assert module.startswith(purelib) and configs == str(Path(purelib) / "stp" / "configs"), where.stdout

    videos = tmp_path / "videos"
    videos.mkdir()
    for k in range(2):
        write_toy_video(videos / f"clip{k}.mp4", offset=5 * k)
    result = run(str(venv / "bin" / "stp"), "pretrain", "--config", "pretrain/cpu_stp", "--data", str(videos),
                 "--run-dir", str(tmp_path / "run"), "--no-progress", "max_steps=1", "batch_size=2",
                 "data.num_workers=0", "data.frames_per_sample=2", "amp=none")
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "run" / "checkpoints" / "step_00000001" / "model.safetensors").is_file()
