"""Print the GPU machine's tested package set: every package the project depends on
(pyproject.toml), the wheels it carries there (wheels.txt) and jax's CUDA plugins, with
the versions installed where this runs. setup.sh writes it to requirements-gpu.lock
(beside requirements.lock, the CPU's set), which run.sh brings back with the results."""

import platform
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CUDA = ("jaxlib", "jax-cuda13-plugin", "jax-cuda13-pjrt", "jax-cuda12-plugin", "jax-cuda12-pjrt")


def names() -> list[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    wheels = [l for l in (ROOT / "experiments/device/wheels.txt").read_text().splitlines()
              if l.strip() and not l.startswith("#")]
    return list(dict.fromkeys(re.split(r"[<>=!\[ ;]", d, 1)[0].lower() for d in deps + wheels + list(CUDA)))


def main() -> None:
    print("# The GPU machine's tested set: written there by experiments/device/setup.sh "
          f"(Python {platform.python_version()}, {platform.machine()}). Do not edit.")
    print("# The CPU's set: requirements.lock. Missing on the machine: listed as comments.")
    for name in names():
        try:
            print(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            print(f"# {name}: not installed")


if __name__ == "__main__":
    sys.exit(main())
