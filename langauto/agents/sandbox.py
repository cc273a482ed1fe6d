"""The agent's OS sandbox: its worker process started inside bubblewrap (``bwrap``, Flatpak's sandbox).

``--sandbox bwrap`` runs the worker (``python -m langauto.agents.worker``) in new namespaces: its own
PID namespace (no other process visible under ``/proc``), no network (a loopback of its own), a
private ``/tmp`` (also its home), a cleared environment, and read-only binds of the system's
``/usr`` and libraries, the Python environment, the project's code and the agent's own files (its
module's package, and every path given as an agent option, such as a checkpoint). Nothing else of
the file system is there: not the output folder, not the committed route files (hidden under an
empty tmpfs), not the caches, not the caller's home. The socket to the route's process is passed
as it is without the sandbox. ``auto`` uses bwrap where it works here and otherwise runs without
it, saying so once; ``none`` runs without it. Every result row records which (``sandbox``).
"""

from __future__ import annotations

import functools
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

MODES = ("auto", "bwrap", "none")
PACKAGES = ("towns", "sumo_scenarios", "langauto", "bevdriver")  # the project's code, bound read-only
SYSTEM = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/etc")
PASSED_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LANG", "LC_ALL", "HF_HUB_OFFLINE",
              "TRANSFORMERS_OFFLINE", "TOKENIZERS_PARALLELISM")
INSTALL_HINT = "Debian/Ubuntu: apt install bubblewrap; Fedora: dnf install bubblewrap"


def _isolation() -> list[str]:
    return ["--unshare-all", "--die-with-parent", "--new-session", "--proc", "/proc", "--dev", "/dev",
            "--tmpfs", "/tmp", "--clearenv", "--setenv", "HOME", "/tmp", "--setenv", "PATH", "/usr/bin:/bin",
            "--chdir", "/tmp"]


def _system() -> list[str]:
    out = []
    for d in SYSTEM:
        if os.path.islink(d):  # /bin -> usr/bin on merged-/usr systems
            out += ["--symlink", os.readlink(d), d]
        elif os.path.isdir(d):
            out += ["--ro-bind", d, d]
    return out


@functools.lru_cache(maxsize=1)
def bwrap_problem() -> str:
    """'' where bwrap runs here, else why not (not installed, or namespaces refused)."""
    exe = shutil.which("bwrap")
    if exe is None:
        return f"bwrap is not installed ({INSTALL_HINT})"
    try:
        done = subprocess.run([exe, *_isolation(), *_system(), "--", "true"], capture_output=True, text=True,
                              timeout=20)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"bwrap does not run here ({type(exc).__name__}: {exc})"
    if done.returncode != 0:
        return f"bwrap does not run here ({(done.stderr.strip().splitlines() or ['exit %d' % done.returncode])[0]})"
    return ""


def resolve(mode: str) -> str:
    """The sandbox a run uses: ``bwrap`` or ``none`` (``auto``: bwrap where it works). ValueError for
    ``bwrap`` where it does not work, or an unknown mode."""
    if mode not in MODES:
        raise ValueError(f"sandbox: expected one of {', '.join(MODES)}, got {mode!r}")
    if mode == "none":
        return "none"
    problem = bwrap_problem()
    if problem and mode == "bwrap":
        raise ValueError(f"sandbox bwrap: {problem}")
    return "none" if problem else "bwrap"


def _option_paths(value) -> list[Path]:
    """Every existing path among an agent option's strings (nested lists and dicts too)."""
    if isinstance(value, str):
        return [Path(value).resolve()] if value and os.path.exists(value) else []
    if isinstance(value, dict):
        return [p for v in value.values() for p in _option_paths(v)]
    if isinstance(value, (list, tuple)):
        return [p for v in value for p in _option_paths(v)]
    return []


def _code_of(module: str) -> Path | None:
    """The folder (a package) or file (a module) that holds ``module``'s top-level name."""
    spec = importlib.util.find_spec(module.split(".")[0])
    if spec is None:
        return None
    if spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0]).resolve()
    return Path(spec.origin).resolve() if spec.origin and os.path.exists(spec.origin) else None


def bwrap_argv(argv: list[str], agent_module: str, options: dict, hidden: tuple[Path, ...] = ()) -> list[str]:
    """``argv`` (the worker's command) inside bwrap, with the binds above; ``hidden``: paths to cover with
    an empty tmpfs even where a bind would show them (the route files are always)."""
    from langauto.routes import ROUTES_DIR

    binds: list[Path] = []
    for prefix in dict.fromkeys((sys.base_prefix, sys.prefix)):
        binds += [Path(prefix), Path(prefix).resolve()]
    for pkg in PACKAGES:
        where = _code_of(pkg)
        if where is not None:
            binds.append(where)
    for extra in (_code_of(agent_module), *_option_paths(options)):
        if extra is not None:
            binds.append(extra)
    args = [shutil.which("bwrap") or "bwrap", *_isolation(), *_system()]
    for b in dict.fromkeys(binds):
        if b.exists():
            args += ["--ro-bind", str(b), str(b)]
    def shown(path) -> bool:  # the path is, or lies inside, a bind
        r = Path(path).resolve()
        return any(r == b or b in r.parents for b in binds)

    for h in (ROUTES_DIR, *hidden):
        if Path(h).is_dir() and shown(h):
            args += ["--tmpfs", str(Path(h).resolve())]
    paths = [p for p in sys.path if p and os.path.isdir(p) and shown(p)]
    code_roots = {str(b.parent) for b in binds}  # a package's parent folder, for ``import package``
    pythonpath = list(dict.fromkeys([*paths, *(r for r in code_roots if r not in ("/", ""))]))
    args += ["--setenv", "PYTHONPATH", os.pathsep.join(pythonpath), "--setenv", "PYTHONDONTWRITEBYTECODE", "1"]
    for var in PASSED_ENV:
        if var in os.environ:
            args += ["--setenv", var, os.environ[var]]
    return [*args, "--", *argv]
