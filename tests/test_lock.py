"""The committed lock: every documented install goes through it, and it pins what CI tests and the image ships."""

from __future__ import annotations

import re
import shlex
from importlib import metadata
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
KEY_PACKAGES = ("torch", "ray", "mlflow", "pettingzoo", "mpe2", "numpy", "gymnasium", "pydantic", "safetensors")


def _pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, sep, version = line.partition("==")
            assert sep and re.fullmatch(r"[\w.\-\[\]]+", name) and version, f"not an exact pin: {line!r}"
            pins[name.lower().replace("_", "-")] = version.strip()
    return pins


def _pip_install_lines(text: str) -> list[list[str]]:
    lines = [line for line in text.replace("\\\n", " ").splitlines() if not line.lstrip().startswith("#")]
    words = [shlex.split(part, comments=True) for line in lines for part in line.split("&&") if "pip" in part]
    return [w for w in words if len(w) > 1 and w[0].endswith("pip") and w[1] == "install"]


def test_lock_pins_the_key_packages_exactly() -> None:
    pins = _pins()
    missing = [p for p in KEY_PACKAGES if p not in pins]
    assert not missing, f"requirements.lock has no pin for {missing}"
    assert "edpc-ray" not in pins and not any(p.startswith("nvidia-") for p in pins), "a CPU lock, project excluded"
    assert "+" not in pins["torch"], "pin torch's version, not its build (+cpu / +cu128)"


def test_every_documented_install_uses_the_lock() -> None:
    readme = (ROOT / "README.md").read_text()
    two_commands = [line for line in readme.splitlines() if line.startswith("python3 -m venv .venv")][:2]
    assert len(two_commands) == 2
    sources = {"README": "\n".join(two_commands), ".ci/run": (ROOT / ".ci" / "run").read_text()}
    sources["Dockerfile"] = (ROOT / "Dockerfile").read_text()
    for where, text in sources.items():
        installs = _pip_install_lines(text)
        assert installs, where
        for words in installs:
            assert "-c" in words and words[words.index("-c") + 1] == "requirements.lock", (where, words)


def test_image_ray_is_the_manifests_ray_version() -> None:
    ray_pin = _pins()["ray"]
    for name in ("raycluster.yaml", "rayjob.yaml"):
        text = (ROOT / "cluster" / name).read_text()
        versions = {doc_value for doc_value in re.findall(r'rayVersion:\s*"([^"]+)"', text)}
        assert versions == {ray_pin}, f"cluster/{name} declares rayVersion {versions}, the lock pins ray {ray_pin}"
        list(yaml.safe_load_all(text))  # still valid YAML


def test_this_environment_matches_the_lock() -> None:
    """What CI tests is what the lock says (an install without -c requirements.lock drifts and fails here)."""
    pins = _pins()
    drift = {}
    for name in KEY_PACKAGES:
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            pytest.fail(f"{name} is not installed")
        if installed.split("+")[0] != pins[name]:
            drift[name] = (installed, pins[name])
    assert not drift, f"installed vs locked: {drift}; install with -c requirements.lock (README, Install)"
