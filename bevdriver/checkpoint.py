"""A BEVDriver checkpoint folder: what is needed to drive, and nothing an installed package has.

```
DIR/config.json     {"model": BEVDriverConfig.to_dict(), "lidar_points": P, "pid": PIDConfig fields}
DIR/weights.pt      float16 state dict of the tensors that differ from a fresh build of the config
DIR/llm/            the LLM's base weights (float16) as a local Hugging Face folder, when it is small
                    (ours); a large one (a 7B folder) is referenced by its absolute path
DIR/manifest.json   a published checkpoint's provenance (bevdriver.publish): its recipe, the commit
                    and wall time of its training, its content hash, its headline rows
```

``content_hash(DIR)``: the checkpoint's identity, a digest of what drives (config.json, weights.pt,
llm/); every result row of the agent carries it (``provenance``).

A fresh build is deterministic (``BEVDriverConfig.seed``; the Q-Former's text side from the
MiniLM wheel; the LLM from ``llm.path``), so a tensor equal to its fresh value is not stored: the
package (or the seed) gives it back at load. Half precision on disk; float32 in memory.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from bevdriver.config import BEVDriverConfig
from langauto import dataset as D
from langauto.control import PIDConfig

DEFAULT_LIDAR_POINTS = 4096


def _build(cfg: BEVDriverConfig):
    from bevdriver.model import BEVDriver

    return BEVDriver(cfg)


def save_checkpoint(model, folder: str | Path, lidar_points: int = DEFAULT_LIDAR_POINTS,
                    pid: PIDConfig = PIDConfig(), extra: dict | None = None) -> Path:
    """Write ``model`` as a checkpoint folder; returns the folder."""
    from bevdriver.llm import save_llm

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cfg = model.cfg
    if _small_llm(cfg):  # our own (small) LLM: its base weights go into the folder, the config points there
        save_llm(model.llm, model.tokenizer, folder / "llm", half=True)
        cfg = dataclasses.replace(cfg, llm=dataclasses.replace(cfg.llm, path="llm"))
    elif not Path(cfg.llm.path).is_absolute():
        cfg = dataclasses.replace(cfg, llm=dataclasses.replace(cfg.llm, path=str(Path(cfg.llm.path).resolve())))
    fresh = _build(_resolved(cfg, folder)).state_dict()
    changed = {k: _stored(v) for k, v in model.state_dict().items() if k not in fresh or not _same(v, fresh[k])}
    torch.save(changed, folder / "weights.pt")
    meta = {"model": cfg.to_dict(), "lidar_points": lidar_points, "pid": dataclasses.asdict(pid), **(extra or {})}
    (folder / "config.json").write_text(json.dumps(meta, indent=1))
    return folder


def content_hash(folder: str | Path) -> str:
    """16 hex digits of SHA-256 over config.json, weights.pt and every file of llm/ (names and bytes):
    two checkpoints that drive alike by their files have the same hash; the manifest is not part of it."""
    import hashlib

    folder = Path(folder)
    files = [folder / "config.json", folder / "weights.pt"] + (
        sorted(f for f in (folder / "llm").rglob("*") if f.is_file()) if (folder / "llm").is_dir() else [])
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(folder)).encode() + b"\0")
        with D.reading(f):
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def provenance(folder: str | Path) -> dict[str, str]:
    """What a result row says made the agent: the checkpoint's content hash and, for a published one,
    its recipe and training commit (from manifest.json)."""
    folder = Path(folder)
    out = {"checkpoint": content_hash(folder)}
    manifest = folder / "manifest.json"
    if manifest.exists():
        m = D.read_json(manifest)
        out.update({k: str(m[k])[:100] for k in ("recipe", "commit") if k in m})
    return out


def _small_llm(cfg: BEVDriverConfig, limit_bytes: int = 200 << 20) -> bool:
    """Whether the LLM travels inside the checkpoint: built by our code, or a folder under ``limit_bytes``
    (a 7B folder is referenced by its absolute path instead)."""
    if cfg.llm.path is None:
        return True
    return sum(f.stat().st_size for f in Path(cfg.llm.path).rglob("*") if f.is_file()) < limit_bytes


def _stored(v: torch.Tensor) -> torch.Tensor:
    return v.detach().cpu().to(torch.float16 if v.is_floating_point() else v.dtype)


def _same(v: torch.Tensor, fresh: torch.Tensor) -> bool:
    """Loading without storing ``v`` gives it back: it equals the fresh value, or rounds to it in float16."""
    v, fresh = v.detach().cpu(), fresh.detach().cpu()
    return torch.equal(v, fresh) or (v.is_floating_point() and torch.equal(_stored(v).to(fresh.dtype), fresh))


def _resolved(cfg: BEVDriverConfig, folder: Path) -> BEVDriverConfig:
    """The config with a relative ``llm.path`` made absolute (relative to the checkpoint folder)."""
    if cfg.llm.path and not Path(cfg.llm.path).is_absolute():
        return dataclasses.replace(cfg, llm=dataclasses.replace(cfg.llm, path=str(folder / cfg.llm.path)))
    return cfg


def load_checkpoint(folder: str | Path):
    """(model in eval mode, meta dict) from a checkpoint folder."""
    folder = Path(folder)
    if not (folder / "config.json").exists() or not (folder / "weights.pt").exists():
        raise FileNotFoundError(f"{folder}: not a BEVDriver checkpoint (config.json and weights.pt expected)")
    meta = D.read_json(folder / "config.json")
    with D.reading(folder / "config.json"):
        cfg = _resolved(BEVDriverConfig.from_dict(meta["model"]), folder)
        points = meta.get("lidar_points", DEFAULT_LIDAR_POINTS)
        if isinstance(points, bool) or not isinstance(points, int) or not 1 <= points <= 1_000_000:
            raise ValueError(f"field lidar_points: expected an int in [1, 1000000], got {points!r}")
        from sumo_scenarios.sensors.rig import PRESETS as RIGS

        if meta.get("rig", "default") not in RIGS:
            raise ValueError(f"field rig: expected one of {', '.join(RIGS)}, got {meta.get('rig')!r}")
    if cfg.llm.path and not (Path(cfg.llm.path) / "config.json").is_file():
        raise ValueError(f"{folder}/config.json: field model.llm.path: {cfg.llm.path} is not a Hugging Face "
                         "model folder")
    weights = folder / "weights.pt"
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch's own messages run to many lines: corrupt, truncated, not a torch file
        raise ValueError(f"{weights}: not a readable torch file ({type(exc).__name__}: corrupt or "
                         "truncated?)") from exc
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise ValueError(f"{weights}: expected a dict of named tensors (a state dict)")
    model = _build(cfg)
    own = model.state_dict()
    unknown = sorted(set(state) - set(own))
    if unknown:
        raise ValueError(f"{weights}: tensors the model does not have: {', '.join(unknown[:5])}")
    wrong = [f"{k} {tuple(v.shape)} (the model's: {tuple(own[k].shape)})" for k, v in state.items()
             if v.shape != own[k].shape]
    if wrong:
        raise ValueError(f"{weights}: tensors of the wrong shape: {', '.join(wrong[:3])}")
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=False)
    return model.eval(), meta
