"""Compiled NLP functions, cached on disk: an IPOPT ``nlpsol`` whose functions are C code.

CasADi generates the C code of an NLP's functions (cost, constraints, their derivatives and the
Lagrangian's Hessian: ``nlpsol.generate_dependencies``); a C compiler builds it into a shared
library, and ``nlpsol`` loads the library in place of the symbolic expressions. The results are
the same iterates (the same operations in the same order, up to the compiler's floating-point
contraction, which the flags turn off), so determinism holds on the compiled path too: the same
``.so``, the same results.

The library is cached in :func:`cache_dir` (``$CEI_SUMO_CACHE``, else ``$XDG_CACHE_HOME/cei-sumo``,
else ``~/.cache/cei-sumo``) under a hash of everything it depends on: the generated C source, the
compiler's version string, the flags and CasADi's version. A build says once on stderr what it
builds and roughly how long it takes; ``cei-sumo cache build`` builds the cache ahead. Without a C
compiler (``$CC``, else ``gcc``, ``cc``, ``clang``, else the ``ziglang`` package's ``zig cc``) the
solver evaluates the expressions in CasADi's own VM, with one warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

FLAGS = ("-O1", "-fPIC", "-shared", "-ffp-contract=off")
"""Compiler flags: ``-O1`` (the generated code is large: higher levels take minutes for a few
per cent), position-independent, no fused multiply-add contraction (the VM's arithmetic)."""

CACHE_ENV = "CEI_SUMO_CACHE"
"""Environment variable naming the cache folder (overrides the XDG default)."""

_WARNED: set = set()


def cache_dir() -> Path:
    """The folder of the compiled libraries (created on first use)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "cei-sumo"


def compiler() -> list[str] | None:
    """The C compiler command (``$CC``, gcc, cc, clang, or ``python -m ziglang cc``), ``None`` if none."""
    cc = os.environ.get("CC")
    if cc:
        return cc.split()
    for name in ("gcc", "cc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    try:
        import ziglang  # noqa: F401
    except ImportError:
        return None
    return [sys.executable, "-m", "ziglang", "cc"]


def _compiler_version(cc: list[str]) -> str:
    try:
        out = subprocess.run(cc + ["--version"], capture_output=True, text=True, timeout=60)
        return out.stdout.splitlines()[0] if out.stdout else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def library(name: str, solver: ca.Function, describe: str = "", expected_s: float = 60.0) -> Path | None:
    """The cached shared library of ``solver``'s NLP functions (built if missing); ``None`` without a
    compiler or when the build fails (a warning each, once per process)."""
    cc = compiler()
    if cc is None:
        _warn_once("no C compiler found (gcc, cc, clang, $CC or the ziglang package): the planner evaluates "
                   "its NLP in CasADi's VM (correct, slower)")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / f"{name}.c"
        cwd = os.getcwd()
        os.chdir(tmp)  # generate_dependencies writes into the working directory
        try:
            solver.generate_dependencies(source.name)
        finally:
            os.chdir(cwd)
        code = source.read_bytes()
        key = hashlib.sha256(code + "\0".join([_compiler_version(cc), *FLAGS, ca.__version__]).encode()).hexdigest()[:20]
        target = cache_dir() / f"{name}-{key}.so"
        if target.exists():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        print(f"cei-sumo: compiling the {describe or name} NLP ({len(code) / 1e6:.1f} MB of C) into {target} "
              f"once; this takes about {expected_s / 60:.0f} min on one core (cei-sumo cache build does it ahead)", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        partial = target.with_suffix(f".{os.getpid()}.tmp")
        try:
            subprocess.run(cc + [*FLAGS, str(source), "-o", str(partial), "-lm"], check=True, capture_output=True)
            os.replace(partial, target)  # atomic: parallel workers never load a half-written library
        except (OSError, subprocess.CalledProcessError) as exc:
            partial.unlink(missing_ok=True)
            _warn_once(f"compiling the {describe or name} NLP failed ({exc}): the planner evaluates it in CasADi's VM")
            return None
        print(f"cei-sumo: compiled {target.name} in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        return target


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def nlpsols(name: str, nlp: dict, variants: dict[str, dict], compiled: bool = True, describe: str = "",
            expected_s: float = 60.0) -> dict[str, ca.Function]:
    """IPOPT ``nlpsol``s of one ``nlp``, one per ``{key: options}``; with ``compiled``, all on the
    functions of one cached library (:func:`library`; the options do not enter the generated code),
    else (or without a compiler) in CasADi's VM."""
    first = next(iter(variants.values()))
    solver = ca.nlpsol(name, "ipopt", nlp, first)
    lib = library(name, solver, describe, expected_s) if compiled else None
    if lib is None:
        return {key: solver if opts is first else ca.nlpsol(name, "ipopt", nlp, opts) for key, opts in variants.items()}
    return {key: ca.nlpsol(name, "ipopt", str(lib), opts) for key, opts in variants.items()}
