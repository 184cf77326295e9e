"""The offline bundle: hash-pinned locks that match pyproject.toml, and a reproducible build.

The fast tests read the locks only. The slow one builds the bundle twice (from the tree and from
a copy with other file times and a stale build folder), compares the two archives member by
member and byte for byte, then installs one with install_bundle.sh into a temporary prefix.
It needs the package index (the build downloads the locked wheels): 1 to 4 minutes here.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from conftest import REPO_ROOT

LOCK = REPO_ROOT / "tools" / "lock" / "bundle.txt"
BUILD_LOCK = REPO_ROOT / "tools" / "lock" / "build.txt"
BUILD_TIMEOUT_S = 900.0  # a bound for a stuck download, never asserted as timing
#: What pip says when it cannot reach the index: a skip, not a failure of the build tools.
NETWORK_DOWN = ("NewConnectionError", "Failed to establish a new connection",
                "Temporary failure in name resolution", "ConnectTimeoutError", "Read timed out")


def read_lock(path: Path) -> dict[str, tuple[Version, list[str]]]:
    """``{canonical name: (pinned version, [sha256 hashes])}`` of a pip-compile lock."""
    text = path.read_text(encoding="utf-8").replace("\\\n", " ")
    pins: dict[str, tuple[Version, list[str]]] = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        spec, *options = line.split()
        assert not spec.startswith("-"), f"{path.name}: option line {line!r} (machine-specific)"
        name, _, version = spec.partition("==")
        assert version, f"{path.name}: {spec!r} is not pinned with =="
        hashes = [option.removeprefix("--hash=sha256:") for option in options]
        assert all(len(h) == 64 and int(h, 16) >= 0 for h in hashes), f"{spec}: bad hash"
        pins[canonicalize_name(name)] = (Version(version), hashes)
    return pins


def project() -> dict[str, object]:
    data: dict[str, object] = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    return data


def test_every_runtime_and_bench_dependency_is_pinned_in_range_with_hashes() -> None:
    """Each dependency of pyproject.toml and its bench extra is pinned, in range, hashed."""
    meta = project()["project"]
    assert isinstance(meta, dict)
    wanted = [*meta["dependencies"], *meta["optional-dependencies"]["bench"]]
    pins = read_lock(LOCK)
    for text in wanted:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not in {LOCK.name}: run tools/lock.sh"
        version, hashes = pins[name]
        assert req.specifier.contains(version, prereleases=True), f"{name}=={version} vs {req}"
        assert hashes, f"{name} has no hash"
    assert all(hashes for _, hashes in pins.values())
    assert "cps-controller" not in pins  # the project's own wheel is built, not locked


def test_the_build_lock_pins_the_build_tools_and_agrees_with_the_bundle_lock() -> None:
    """build.txt holds setuptools, wheel and mypy in range, and every package the bundle lock
    also pins at the same version (a compiled wheel is checked against the shipped ones)."""
    build = read_lock(BUILD_LOCK)
    bundle = read_lock(LOCK)
    build_system = project()["build-system"]
    assert isinstance(build_system, dict)
    for text in [*build_system["requires"], "mypy>=1.10"]:  # + tools/buildsys' compile needs
        req = Requirement(text)
        assert req.specifier.contains(build[canonicalize_name(req.name)][0], prereleases=True)
    shared = set(build) & set(bundle)
    assert {"numpy", "pydantic", "python-can", "cantools", "structlog"} <= shared
    assert {name: build[name][0] for name in shared} == {name: bundle[name][0] for name in shared}


def test_build_bundle_refuses_an_extra_the_lock_does_not_hold(tmp_path: Path) -> None:
    """EXTRAS=plots exits 2 naming the lock, before anything is downloaded or built."""
    result = subprocess.run(
        ["bash", str(REPO_ROOT / "tools" / "build_bundle.sh"), str(tmp_path)],
        env={**os.environ, "EXTRAS": "plots"}, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2 and "tools/lock/bundle.txt" in result.stderr
    assert list(tmp_path.iterdir()) == []


# --- the reproducible build (slow: downloads the locked wheels) ------------------------------


def members(archive: Path) -> list[tuple[object, ...]]:
    """Every member of a .tar.gz with its metadata and content hash; wheels also by entry."""
    rows: list[tuple[object, ...]] = []
    with tarfile.open(archive, "r:gz") as tar:
        for info in tar.getmembers():
            data = tar.extractfile(info).read() if info.isfile() else b""  # type: ignore[union-attr]
            rows.append((info.name, info.type, oct(info.mode), info.mtime, info.uid, info.gid,
                         info.uname, info.gname, hashlib.sha256(data).hexdigest()))
            if info.name.endswith(".whl"):
                with zipfile.ZipFile(io.BytesIO(data)) as wheel:
                    rows.extend((f"{info.name}!{entry.filename}", entry.date_time,
                                 entry.external_attr, entry.CRC) for entry in wheel.infolist())
    return rows


def build(root: Path, out: Path, epoch: str) -> Path:
    result = subprocess.run(
        ["bash", str(root / "tools" / "build_bundle.sh"), str(out)],
        env={**os.environ, "SOURCE_DATE_EPOCH": epoch, "PIP_DEFAULT_TIMEOUT": "30"},
        capture_output=True, text=True, timeout=BUILD_TIMEOUT_S,
    )
    if result.returncode != 0 and any(sign in result.stderr for sign in NETWORK_DOWN):
        pytest.skip(f"the package index is unreachable: {result.stderr[-500:]}")
    assert result.returncode == 0, f"build_bundle.sh failed:\n{result.stderr[-4000:]}"
    (archive,) = out.glob("cps-controller-*.tar.gz")
    return archive


def copy_of_the_tree(target: Path) -> Path:
    """The source tree as a fresh checkout would have it (new file times), plus the leftovers
    of an earlier build that must not reach the bundle."""
    skip = shutil.ignore_patterns(".git", ".venv*", "build", "dist", "runs", "__pycache__",
                                  "*.egg-info", ".*_cache", ".hypothesis")
    shutil.copytree(REPO_ROOT, target, ignore=skip, copy_function=shutil.copy)
    stale = target / "build" / "lib" / "cps_controller" / "stale_module.py"
    stale.parent.mkdir(parents=True)
    stale.write_text("raise RuntimeError('a stale build file reached the bundle')\n")
    (target / "src" / "cps_controller.egg-info").mkdir()
    (target / "src" / "cps_controller.egg-info" / "SOURCES.txt").write_text("stale\n")
    return target


@pytest.mark.slow
def test_two_builds_give_the_same_bundle_and_it_installs(tmp_path: Path) -> None:
    """Two builds (the tree, and a copy with new file times and stale build output) give
    byte-identical archives with the same members; the bundle installs offline from the lock,
    and not once a wheel in it was changed."""
    if "site-packages" in str(Path(__import__("cps_controller").__file__)):
        pytest.skip("tests the build tools of the source tree; run once, from the source run")
    epoch = subprocess.run(["git", "-C", str(REPO_ROOT), "log", "-1", "--format=%ct"],
                           capture_output=True, text=True, check=False).stdout.strip()
    epoch = epoch or "1700000000"
    first = build(REPO_ROOT, tmp_path / "out1", epoch)
    second = build(copy_of_the_tree(tmp_path / "tree"), tmp_path / "out2", epoch)
    rows_first, rows_second = members(first), members(second)
    assert [r for r in rows_first if r not in rows_second] == []
    assert [r for r in rows_second if r not in rows_first] == []
    assert first.read_bytes() == second.read_bytes()
    names = {str(row[0]) for row in rows_first}
    assert not any("stale" in name or "egg-info" in name for name in names)
    wheels = {name.rsplit("/", 1)[1] for name in names if name.endswith(".whl")}
    pins = read_lock(LOCK)
    for name, (version, _) in pins.items():  # one wheel per pin, at the pinned version
        assert [w for w in wheels if canonicalize_name(w.split("-")[0]) == name
                and Version(w.split("-")[1]) == version], f"no wheel for {name}=={version}"
    assert len(wheels) == len(pins) + 1  # + cps_controller itself

    with tarfile.open(first, "r:gz") as tar:
        tar.extractall(tmp_path / "unpacked", filter="data")
    (bundle,) = (tmp_path / "unpacked").iterdir()
    prefix = tmp_path / "prefix"
    result = subprocess.run(
        ["bash", str(bundle / "install_bundle.sh")],
        env={**os.environ, "PREFIX": str(prefix), "NO_SYSTEMD": "1", "PYTHON": sys.executable},
        capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, cwd=bundle,
    )
    assert result.returncode == 0, f"install_bundle.sh failed:\n{result.stderr[-4000:]}"
    listed = subprocess.run(
        [str(prefix / "venv" / "bin" / "python"), "-m", "pip", "list", "--format=freeze"],
        capture_output=True, text=True, check=True,
    ).stdout
    installed = {canonicalize_name(n): Version(v)
                 for n, _, v in (line.partition("==") for line in listed.split())}
    assert {name: installed.get(name) for name in pins} == {n: v for n, (v, _) in pins.items()}
    assert installed[canonicalize_name("cps-controller")] == Version(
        str(project()["project"]["version"]))  # type: ignore[index]

    # A wheel changed after the build: the install stops at the checksums, before any venv.
    with tarfile.open(first, "r:gz") as tar:
        tar.extractall(tmp_path / "tampered", filter="data")
    (tampered,) = (tmp_path / "tampered").iterdir()
    (wheel,) = (tampered / "wheelhouse").glob("structlog-*.whl")
    wheel.write_bytes(wheel.read_bytes() + b"\0")
    result = subprocess.run(
        ["bash", str(tampered / "install_bundle.sh")],
        env={**os.environ, "PREFIX": str(tmp_path / "prefix2"), "NO_SYSTEMD": "1"},
        capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, cwd=tampered,
    )
    assert result.returncode != 0 and "FAILED" in result.stdout + result.stderr
    assert not (tmp_path / "prefix2").exists()
