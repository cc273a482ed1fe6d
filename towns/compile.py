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


OPENDRIVE_OPTIONS = (  # a converted map gets what our towns have: sidewalks, crossings, walking areas, 40 s lights
    "--offset.disable-normalization", "true",
    "--sidewalks.guess", "true",
    "--sidewalks.guess.min-speed", "0",  # every urban road: netconvert's default (5.8 m/s) leaves slow streets bare
    "--sidewalks.guess.max-speed", "19.5",  # not on highways (70 km/h and above)
    "--default.sidewalk-width", "2.0",
    "--crossings.guess", "true",
    "--walkingareas", "true",
    "--tls.default-type", "static",
    "--tls.rebuild", "true",
    "--tls.cycle.time", "40",
    "--no-turnarounds.except-deadend", "true",
    "--no-warnings", "true",
)
SNIFF_BYTES = 1 << 16  # how much of a map file is read to tell what it is
_ROOT = re.compile(rb"<\s*([A-Za-z_][\w.:-]*)")


def map_name(path: Path) -> str:
    """A file-name-safe name for a map: its file name without .net.xml/.xodr, other characters as '_'."""
    name = Path(path).name
    for suffix in (".net.xml", ".xodr"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")
    return safe or "map"


def check_map_file(path: Path, kind: str) -> Path:
    """Raise BuildError unless ``path`` is a readable file whose XML root is ``net`` (kind 'sumo', with a
    ``<location>``) or ``OpenDRIVE`` (kind 'opendrive'): a wrong file fails here, not deep in sumolib."""
    path = Path(path)
    what = "SUMO network (.net.xml)" if kind == "sumo" else "OpenDRIVE map (.xodr)"
    if not path.exists():
        raise BuildError(f"{path}: no such {'network' if kind == 'sumo' else 'OpenDRIVE'} file")
    if not path.is_file():
        raise BuildError(f"{path}: is a folder, not a {what}")
    try:
        with path.open("rb") as fh:
            head = fh.read(SNIFF_BYTES)
    except OSError as exc:
        raise BuildError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    body = re.sub(rb"<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>]*>", b"", head, flags=re.S).lstrip(b"\xef\xbb\xbf \t\r\n")
    m = _ROOT.match(body)
    root = m.group(1).decode("ascii", "replace") if m else None
    want = "net" if kind == "sumo" else "OpenDRIVE"
    if root != want:
        found = f"<{root}>" if root else ("no XML" if b"\0" not in head else "binary data")
        raise BuildError(f"{path}: not a {what}: expected the root element <{want}>, found {found}")
    if kind == "sumo" and b"<location" not in head:
        raise BuildError(f"{path}: not a SUMO network (.net.xml): no <location> element (write it with netconvert)")
    return path


def convert_opendrive(xodr: Path, out_dir: Path | None = None) -> Path:
    """Convert an OpenDRIVE map with netconvert (cached by the file's content and the options).

    The map gets guessed sidewalks, crossings and walking areas and rebuilt 40 s light programs
    (:data:`OPENDRIVE_OPTIONS`). The conversion runs in a temporary folder renamed into the cache when
    it succeeds, so a failed one leaves nothing; ``out_dir`` gets a copy named after the map.
    """
    xodr = check_map_file(Path(xodr), "opendrive")
    name = map_name(xodr)
    import sumo

    data = xodr.read_bytes()
    key = hashlib.sha256(b"\0".join([data, " ".join(OPENDRIVE_OPTIONS).encode(),
                                      getattr(sumo, "__version__", "1.28").encode()])).hexdigest()[:16]
    cached = cache_dir() / "opendrive" / f"{name}-{key}"
    target = cached / f"{name}.net.xml"
    if not target.exists():
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmpd = Path(tempfile.mkdtemp(dir=cached.parent, prefix=f".{name}-"))
        try:
            (tmpd / "map.xodr").write_bytes(data)
            run_tool("netconvert", ["--opendrive-files", "map.xodr", "--output-file", f"{name}.net.xml",
                                    *OPENDRIVE_OPTIONS], tmpd)
            (tmpd / "map.xodr").unlink()
            strip_header(tmpd / f"{name}.net.xml")
            os.replace(tmpd, cached)
        except OSError:
            if not target.exists():
                raise
        finally:
            shutil.rmtree(tmpd, ignore_errors=True)
    if out_dir is None:
        return target
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(target, out_dir / target.name)  # always the current map's conversion, never a stale file
    return out_dir / target.name
