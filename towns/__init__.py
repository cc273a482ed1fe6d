"""SUMO networks modelled on CARLA's towns, authored in code and compiled with netconvert.

``build_town("Town03")`` returns the paths of the cached ``.net.xml`` and ``.poly.xml``;
``resolve_net`` accepts a town name, a ``.net.xml`` path or an OpenDRIVE ``.xodr`` path.
"""

from __future__ import annotations

from pathlib import Path

from towns import polygons, town01, town02, town03, town04, town05, town06, town07, town10
from towns.compile import BuildError, TownFiles, check_map_file, compile_spec, convert_opendrive, map_name
from towns.spec import NetSpec

BUILDERS = {
    "Town01": town01.build, "Town02": town02.build, "Town03": town03.build, "Town04": town04.build,
    "Town05": town05.build, "Town06": town06.build, "Town07": town07.build, "Town10": town10.build,
}
TOWN_NAMES = tuple(BUILDERS)


def town_spec(name: str) -> NetSpec:
    if name not in BUILDERS:
        raise BuildError(f"unknown town {name!r}: expected one of {', '.join(TOWN_NAMES)}")
    spec = BUILDERS[name]()
    spec.polygons.extend(polygons.generate(spec))
    return spec


def build_town(name: str, out_dir: Path | None = None) -> TownFiles:
    """Build (or fetch from the cache) one town; copy it to ``out_dir`` when given."""
    return compile_spec(town_spec(name), out_dir)


def resolve_net(ref: str | Path) -> TownFiles:
    """A town name, a ``.net.xml`` file or an OpenDRIVE ``.xodr`` file -> the files to simulate.

    A file is checked to be what its name says (:func:`towns.compile.check_map_file`) before any use;
    the returned name is :func:`map_name` of the file (safe characters, never its path).
    """
    ref_s = str(ref)
    if ref_s in BUILDERS:
        return build_town(ref_s)
    path = Path(ref_s)
    if ref_s.endswith(".xodr"):
        return TownFiles(map_name(path), convert_opendrive(path), None)
    if ref_s.endswith(".net.xml"):
        check_map_file(path, "sumo")
        poly = path.with_name(path.name[: -len(".net.xml")] + ".poly.xml")
        return TownFiles(map_name(path), path, poly if poly.is_file() else None)
    if not ref_s.strip():
        raise BuildError(f"an empty town name: expected one of {', '.join(TOWN_NAMES)} or a .net.xml/.xodr path")
    raise BuildError(f"{ref_s!r} is neither a town ({', '.join(TOWN_NAMES)}) nor a .net.xml/.xodr file")


def is_map_file(ref: str | Path) -> bool:
    """A bring-your-own map reference (a .net.xml or .xodr path) rather than a town name."""
    return str(ref).endswith((".net.xml", ".xodr"))


def map_label(ref: str | Path) -> str:
    """What names a map in ids and output files: the town name, or the map file's safe name."""
    return str(ref) if str(ref) in BUILDERS else map_name(Path(str(ref)))


def check_map_ref(ref: str) -> str:
    """``ref`` if it names a town or an existing map file of the right kind; BuildError otherwise (no build)."""
    if ref in BUILDERS:
        return ref
    if ref.endswith(".net.xml"):
        check_map_file(Path(ref), "sumo")
    elif ref.endswith(".xodr"):
        check_map_file(Path(ref), "opendrive")
    else:
        resolve_net(ref)  # raises the 'neither a town nor a file' error
    return ref


__all__ = ["BuildError", "TOWN_NAMES", "TownFiles", "build_town", "check_map_ref", "is_map_file", "map_label",
           "map_name", "resolve_net", "town_spec"]
