"""Compile CasADi functions to a shared library with the system C compiler, cached on disk.

The cache key is a SHA-256 of the generated C source (which fixes the problem's structure:
horizon, slots, mass, integrator), the compiler and its flags, the CasADi version and the
CPU model (the default flags include -march=native). The library lives in
$FORMATION_CACHE_DIR, else ~/.cache/bearing-formations. Without a C compiler the
uncompiled CasADi functions are returned (logged once).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from formation.cache import default_cache_dir

LOG = logging.getLogger(__name__)
_warned_no_compiler = False


@dataclass(frozen=True)
class CompileOptions:
    compiler: str = "gcc"
    flags: tuple[str, ...] = ("-O3", "-march=native")
    enabled: bool = True
    """False: use the uncompiled CasADi virtual machine (slower, no build)."""


@dataclass(frozen=True)
class CompiledFunctions:
    functions: dict[str, ca.Function] = field(repr=False)
    compiled: bool
    cache_hit: bool
    build_s: float
    library: Path | None
    key: str


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def generate_source(functions: list[ca.Function], stem: str) -> str:
    generator = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    return generator.dump()


def cache_key(source: str, options: CompileOptions) -> str:
    digest = hashlib.sha256()
    for part in (source, options.compiler, " ".join(options.flags),
                 ca.__version__,  # type: ignore[attr-defined]  # not in casadi's stub
                 platform.machine(), _cpu_model()):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()[:20]


def _find_compiler(options: CompileOptions) -> str | None:
    return shutil.which(os.environ.get("CC", options.compiler))


@contextlib.contextmanager
def _build_lock(library: Path) -> Iterator[None]:
    """Held while `library` is looked up and built: processes that start together (a
    swarm's agents, parallel test workers) compile it once; the others wait, then load it."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with open(library.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _compile(source: str, library: Path, compiler: str, flags: tuple[str, ...],
             link_flags: tuple[str, ...] = ()) -> None:
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        c_file = Path(tmp) / f"{library.stem}.c"
        c_file.write_text(source)
        tmp_library = Path(tmp) / library.name
        subprocess.run([compiler, *flags, "-fPIC", "-shared", str(c_file), "-o",
                        str(tmp_library), *link_flags, "-lm"],
                       check=True, capture_output=True, text=True)
        os.replace(tmp_library, library)  # atomic: concurrent builders never see half a file


def compile_cached(functions: list[ca.Function], stem: str, options: CompileOptions,
                   cache_dir: Path | None = None, extra_source: str = "",
                   link_flags: tuple[str, ...] = ()) -> CompiledFunctions:
    """Compiled versions of `functions` (same names), from the cache when possible.

    `extra_source` is appended to the generated C (it may call the functions) and
    `link_flags` go after the source on the compiler's command line; both enter the key."""
    global _warned_no_compiler
    start = time.perf_counter()
    by_name = {f.name(): f for f in functions}
    compiler = _find_compiler(options) if options.enabled else None
    if compiler is None:
        if options.enabled and not _warned_no_compiler:
            LOG.warning("no C compiler '%s' found: using the uncompiled NMPC (slower)",
                        options.compiler)
            _warned_no_compiler = True
        return CompiledFunctions(by_name, False, False, time.perf_counter() - start, None, "")
    source = generate_source(functions, stem) + extra_source
    key = cache_key(source + "\0".join(link_flags), options)
    library = (cache_dir or default_cache_dir()) / f"{stem}_{key}.so"
    with _build_lock(library):
        cache_hit = library.exists()
        if not cache_hit:
            try:
                _compile(source, library, compiler, options.flags, link_flags)
            except (subprocess.CalledProcessError, OSError) as exc:
                detail = getattr(exc, "stderr", "") or str(exc)
                LOG.warning("compiling the NMPC failed, using the uncompiled path: %s",
                            detail[-400:])
                return CompiledFunctions(by_name, False, False, time.perf_counter() - start,
                                         None, key)
    loaded = {name: ca.external(name, str(library)) for name in by_name}
    build_s = time.perf_counter() - start
    LOG.info("NMPC library %s (%s) in %.2f s", library.name,
             "cached" if cache_hit else "compiled", build_s)
    return CompiledFunctions(loaded, True, cache_hit, build_s, library, key)
