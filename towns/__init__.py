"""SUMO networks modelled on CARLA's towns, authored in code and compiled with netconvert.

``build_town("Town03")`` returns the paths of the cached ``.net.xml`` and ``.poly.xml``;
``resolve_net`` accepts a town name, a ``.net.xml`` path or an OpenDRIVE ``.xodr`` path.
"""

from __future__ import annotations

from pathlib import Path

from towns import polygons, town01, town02, town03, town04, town05, town06, town07, town10
from towns.compile import BuildError, TownFiles, compile_spec, convert_opendrive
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
    """A town name, a ``.net.xml`` file or an OpenDRIVE ``.xodr`` file -> the files to simulate."""
    ref_s = str(ref)
    if ref_s in BUILDERS:
        return build_town(ref_s)
    path = Path(ref_s)
    if ref_s.endswith(".xodr"):
        return TownFiles(path.stem, convert_opendrive(path), None)
    if ref_s.endswith(".net.xml"):
        if not path.exists():
            raise BuildError(f"{path}: no such network file")
        poly = path.with_name(path.name[: -len(".net.xml")] + ".poly.xml")
        return TownFiles(path.name[: -len(".net.xml")], path, poly if poly.exists() else None)
    raise BuildError(f"{ref_s!r} is neither a town ({', '.join(TOWN_NAMES)}) nor a .net.xml/.xodr file")


__all__ = ["BuildError", "TOWN_NAMES", "TownFiles", "build_town", "resolve_net", "town_spec"]
