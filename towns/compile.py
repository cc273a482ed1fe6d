"""Compile a :class:`~towns.spec.NetSpec` with netconvert, cached by content.

netconvert and netgenerate come from the ``eclipse-sumo`` wheel; nothing needs a
system SUMO or a hand-set ``SUMO_HOME``. Outputs live under the cache folder
(``$XDG_CACHE_HOME/langauto`` or ``~/.cache/langauto``), keyed by a hash of
the plain XML and the netconvert options, so a second build is a file copy.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from towns.spec import NetSpec

NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",
    "--crossings.guess", "true",
    "--roundabouts.guess", "false",
    "--walkingareas", "true",
    "--no-turnarounds.except-deadend", "true",
    "--junctions.corner-detail", "5",
    "--junctions.limit-turn-speed", "5.5",
    "--tls.default-type", "static",
    "--tls.cycle.time", "40",  # short cycles, as CARLA's lights: a red wait stays within the route timeouts
    "--default.sidewalk-width", "2.0",
    "--rectangular-lane-cut", "false",
    "--no-warnings", "true",
)
_HEADER = re.compile(r"<!-- generated on .*?-->\s*", re.S)


class BuildError(RuntimeError):
    """netconvert failed, or an input network could not be read."""


def sumo_home() -> Path:
    """SUMO's data folder inside the eclipse-sumo wheel (also exported for libsumo)."""
    import sumo  # the eclipse-sumo wheel's package: paths only, no simulation

    os.environ.setdefault("SUMO_HOME", sumo.SUMO_HOME)
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> str:
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise BuildError(f"{name} not found at {path}: is the eclipse-sumo wheel installed?")
    return str(path)


def cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "langauto"


def run_tool(name: str, args: list[str], cwd: Path) -> None:
    proc = subprocess.run([sumo_binary(name), *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{name} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")


def strip_header(path: Path) -> None:
    """Drop the 'generated on <date>' comment so builds are byte-identical."""
    text = path.read_text()
    path.write_text(_HEADER.sub("", text, count=1))


@dataclass(frozen=True)
class TownFiles:
    name: str
    net: Path
    poly: Path | None


def compile_spec(spec: NetSpec, out_dir: Path | None = None) -> TownFiles:
    """Write plain XML, run netconvert (or reuse the cache), copy to ``out_dir`` if given."""
    nod, edg, poly = spec.nodes_xml(), spec.edges_xml(), spec.polygons_xml()
    import sumo

    key = hashlib.sha256("\0".join([nod, edg, poly, " ".join(NETCONVERT_OPTIONS),
                                    getattr(sumo, "__version__", "1.28")]).encode()).hexdigest()[:16]
    cached = cache_dir() / "towns" / f"{spec.name}-{key}"
    net, polyf = cached / f"{spec.name}.net.xml", cached / f"{spec.name}.poly.xml"
    if not net.exists():
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmpd = Path(tempfile.mkdtemp(dir=cached.parent, prefix=f".{spec.name}-"))
        try:
            (tmpd / "plain.nod.xml").write_text(nod)
            (tmpd / "plain.edg.xml").write_text(edg)
            (tmpd / f"{spec.name}.poly.xml").write_text(poly)
            run_tool("netconvert", ["--node-files", "plain.nod.xml", "--edge-files", "plain.edg.xml",
                                    "--output-file", f"{spec.name}.net.xml", *NETCONVERT_OPTIONS], tmpd)
            strip_header(tmpd / f"{spec.name}.net.xml")
            os.replace(tmpd, cached)  # atomic: a half-built town never lands in the cache
        except OSError:
            if not net.exists():
                raise
        finally:
            shutil.rmtree(tmpd, ignore_errors=True)
    if out_dir is None:
        return TownFiles(spec.name, net, polyf)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(net, out_dir / net.name)
    shutil.copyfile(polyf, out_dir / polyf.name)
    return TownFiles(spec.name, out_dir / net.name, out_dir / polyf.name)


def convert_opendrive(xodr: Path, out_dir: Path | None = None) -> Path:
    """Convert an OpenDRIVE map with netconvert (cached by the file's content)."""
    xodr = Path(xodr)
    if not xodr.exists():
        raise BuildError(f"{xodr}: no such OpenDRIVE file")
    key = hashlib.sha256(xodr.read_bytes()).hexdigest()[:16]
    target_dir = Path(out_dir) if out_dir else cache_dir() / "opendrive" / f"{xodr.stem}-{key}"
    target = target_dir / f"{xodr.stem}.net.xml"
    if not target.exists():
        target_dir.mkdir(parents=True, exist_ok=True)
        run_tool("netconvert", ["--opendrive-files", str(xodr.resolve()), "--output-file", str(target),
                                "--offset.disable-normalization", "true", "--no-warnings", "true"], target_dir)
        strip_header(target)
    return target
