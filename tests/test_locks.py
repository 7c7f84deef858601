"""The pinned package sets agree with pyproject.toml's ranges: requirements.lock (the CPU's
set) with the dependencies, requirements-gpu.lock (the GPU machine's, tracked: written there by
experiments/device/setup.sh) with the dependencies it holds and the gpu extra."""

from __future__ import annotations

import re
import tomllib

from packaging.requirements import Requirement

from ballbeam_mjx.config import REPO_ROOT


def _pins(path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            out[re.sub(r"[-_.]+", "-", name).lower()] = version.strip()
    return out


def _requirements(extra: str = ""):
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    deps = project["optional-dependencies"][extra] if extra else project["dependencies"]
    return [Requirement(d) for d in deps]


def _check(pins: dict, reqs, every: bool) -> list[str]:
    bad = []
    for r in reqs:
        name = re.sub(r"[-_.]+", "-", r.name).lower()
        if name not in pins:
            bad += [f"{name}: not pinned"] if every else []
        elif not r.specifier.contains(pins[name], prereleases=True):
            bad.append(f"{name}=={pins[name]} outside {r.specifier}")
    return bad


def test_the_cpu_lock_pins_every_dependency_within_its_range():
    assert _check(_pins(REPO_ROOT / "requirements.lock"), _requirements(), every=True) == []


def test_the_gpu_lock_is_within_the_ranges_and_the_gpu_extra():
    path = REPO_ROOT / "requirements-gpu.lock"
    assert path.is_file(), "requirements-gpu.lock is tracked: a GPU run's setup.sh writes it"
    pins = _pins(path)
    assert _check(pins, _requirements(), every=False) == []
    assert _check(pins, _requirements("gpu"), every=True) == []
