"""The NMPC step as one native call: agent/nmpc_native_step.c.

The QP of each SQP iteration is solved in C by the Riccati interior-point method of that
file (`NmpcConfig.qp_solver = "riccati"`, the default) or by HPIPM's OCP QP IPM called
directly (`"hpipm"`).

`build_native_step` appends the C step to the CasADi-generated QP-data, objective and
roll-out functions and compiles them into one shared library (agent/nmpc_cache, the one disk
cache, keyed by the whole source, the flags, the CasADi version and the CPU), linked against
the `libhpipm`/`libblasfeo` that the casadi wheel ships. `NativeStep.step` fills one
preallocated buffer with the raw inputs (`RawLayout`); the C code packs and checks the
parameters, shifts the previous plan, runs the SQP iterations, checks the result and keeps
the plan. Where that cannot be built, `build_native_step` returns None (logged once) and
BearingNmpc keeps its CasADi path.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np

from agent.nmpc_cache import CompiledFunctions, CompileOptions, compile_cached
from agent.nmpc_model import INPUT_SIZE, STATE_SIZE, OcpFunctions

LOG = logging.getLogger(__name__)
_warned: set[str] = set()
SOURCE = Path(__file__).with_name("nmpc_native_step.c")
QP_SOLVERS = {"hpipm": 0, "riccati": 1}
"""The native step's QP solvers: HPIPM's OCP QP IPM, or the Riccati IPM of the C source."""
HPIPM_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
"""enum hpipm_mode of hpipm_common.h."""
STATUS_CODES = ("ok", "fallback_shifted", "fallback_hover", "invalid_input")
"""The C step's status codes, as agent.modes.SolverStatus values."""
PROFILE_PARTS = ("pack", "guess", "qp_data", "qp_set", "qp_solve", "finish", "total")
"""Accumulated milliseconds per part of the C step (nmpc_native_profile)."""


def _warn_once(message: str, *args: object) -> None:
    if message not in _warned:
        _warned.add(message)
        LOG.warning(message, *args)


def casadi_dir() -> Path:
    return Path(os.path.dirname(ca.__file__))


@dataclass(frozen=True)
class StepSettings:
    """What the C step needs besides the problem's shape."""

    input_lower: np.ndarray
    input_upper: np.ndarray
    hover_input: np.ndarray
    control_period_s: float
    interval_s: float
    horizon_s: float
    time_budget_ms: float
    sqp_iterations: int
    cold_start_iterations: int
    hpipm_mode: str
    hpipm_max_iterations: int
    hpipm_riccati: int
    """HPIPM's ric_alg: 0 classical, 1 square-root, -1 the mode's default."""
    qp_solver: str
    """A key of QP_SOLVERS."""
    weight_tail: np.ndarray
    """The configured weights: the parameter vector's tail."""

    def vector(self) -> np.ndarray:
        if self.hpipm_mode not in HPIPM_MODES:
            raise ValueError(f"hpipm_mode {self.hpipm_mode!r}: one of {sorted(HPIPM_MODES)}")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver {self.qp_solver!r}: one of {sorted(QP_SOLVERS)}")
        return np.concatenate([
            self.input_lower, self.input_upper, self.hover_input,
            [self.control_period_s, self.interval_s, self.horizon_s, self.time_budget_ms,
             self.sqp_iterations, self.cold_start_iterations, HPIPM_MODES[self.hpipm_mode],
             self.hpipm_max_iterations, self.hpipm_riccati, QP_SOLVERS[self.qp_solver]],
            self.weight_tail]).astype(float)


@dataclass(frozen=True)
class RawLayout:
    """Slices of the raw-input buffer (NmpcInputs as read, before any check)."""

    slots: int
    observed_slots: int

    def slices(self) -> Mapping[str, slice]:
        """Name -> slice of the buffer (made once per layout, shared and read-only)."""
        return _slices(self.slots, self.observed_slots)

    @property
    def size(self) -> int:
        return 16 + 15 * self.slots + 14 * self.observed_slots


@functools.cache
def _slices(k: int, m: int) -> Mapping[str, slice]:
    sizes = {"q": 4, "v": 3, "bearings": 3 * k, "desired": 3 * k, "weights": k,
             "d_hat": k, "v_d": 3, "v_f": 3, "v_n": 3 * k, "yaw_rate": 1,
             "obs_weights": m, "obs_directions": 3 * m, "obs_desired": 3 * m,
             "obs_d_hat": m, "obs_velocities": 3 * m, "yaw_agreement": 2,
             "sep_velocities": 3 * (k + m), "fov_flags": k}
    out, offset = {}, 0
    for name, size in sizes.items():
        out[name] = slice(offset, offset + size)
        offset += size
    return MappingProxyType(out)


class NativeStep:
    """One C solver instance (its memory is allocated once, in nmpc_native_create)."""

    def __init__(self, library: Path, settings: StepSettings, horizon_steps: int,
                 slots: int, observed_slots: int) -> None:
        self._lib = ctypes.CDLL(str(library))
        pointer = ctypes.POINTER(ctypes.c_double)
        self._lib.nmpc_native_create.restype = ctypes.c_void_p
        self._lib.nmpc_native_create.argtypes = [pointer]
        self._lib.nmpc_native_free.argtypes = [ctypes.c_void_p]
        self._lib.nmpc_native_step.argtypes = [ctypes.c_void_p, pointer, ctypes.c_int, pointer]
        self._lib.nmpc_native_step.restype = ctypes.c_int
        self._lib.nmpc_native_plan.argtypes = [ctypes.c_void_p, pointer, pointer, pointer]
        self._lib.nmpc_native_last.argtypes = [ctypes.c_void_p, pointer, pointer]
        self._lib.nmpc_native_profile.argtypes = [ctypes.c_void_p, pointer, ctypes.c_int]
        self._lib.nmpc_native_reset.argtypes = [ctypes.c_void_p]
        sizes = (ctypes.c_int * 8)()
        self._lib.nmpc_native_sizes(sizes)
        self.layout = RawLayout(slots, observed_slots)
        expected = (horizon_steps, slots, observed_slots)
        if tuple(sizes[:3]) != expected or sizes[4] != self.layout.size:
            raise RuntimeError(f"native NMPC library {library.name} has shape {tuple(sizes)}")
        self.horizon_steps, self.parameter_count = horizon_steps, sizes[3]
        self.variable_count, profile_size = sizes[7], sizes[6]
        self._config = settings.vector()
        handle = self._lib.nmpc_native_create(self._config.ctypes.data_as(pointer))
        if not handle:
            raise RuntimeError("nmpc_native_create refused the QP layout (not stage-wise)")
        self._handle = ctypes.c_void_p(handle)
        self.raw = np.zeros(self.layout.size)
        self.out = np.zeros(sizes[5])
        self._raw_ptr = self.raw.ctypes.data_as(pointer)
        self._out_ptr = self.out.ctypes.data_as(pointer)
        self._states = np.zeros((horizon_steps + 1, STATE_SIZE))
        self._inputs = np.zeros((horizon_steps, INPUT_SIZE))
        self._profile = np.zeros(profile_size)
        self._step = self._lib.nmpc_native_step

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle is not None:
            self._lib.nmpc_native_free(handle)

    def step(self, invalid: bool) -> int:
        """Run one step on self.raw; the result is in self.out (see the C source)."""
        return int(self._step(self._handle, self._raw_ptr, int(invalid), self._out_ptr))

    def reset(self) -> None:
        self._lib.nmpc_native_reset(self._handle)

    def plan(self) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """(states, inputs, yaw_world_rad, age_s) of the stored plan, copies."""
        pointer = ctypes.POINTER(ctypes.c_double)
        yaw_age = np.zeros(2)
        have = self._lib.nmpc_native_plan(self._handle, self._states.ctypes.data_as(pointer),
                                          self._inputs.ctypes.data_as(pointer),
                                          yaw_age.ctypes.data_as(pointer))
        if not have:
            return None
        return self._states.copy(), self._inputs.copy(), float(yaw_age[0]), float(yaw_age[1])

    def last_problem(self) -> tuple[np.ndarray, np.ndarray]:
        """(parameters, initial guess) of the last step that got past the input checks."""
        pointer = ctypes.POINTER(ctypes.c_double)
        p, guess = np.zeros(self.parameter_count), np.zeros(self.variable_count)
        self._lib.nmpc_native_last(self._handle, p.ctypes.data_as(pointer),
                                   guess.ctypes.data_as(pointer))
        return p, guess

    def profile(self, reset: bool = False) -> dict[str, float]:
        """Milliseconds per part summed over the calls so far, `calls` and `qp_iterations`
        (IPM iterations; the Riccati solver counts its first, barrier-free, pass as one)."""
        pointer = ctypes.POINTER(ctypes.c_double)
        self._lib.nmpc_native_profile(self._handle, self._profile.ctypes.data_as(pointer),
                                      int(reset))
        out = dict(zip(PROFILE_PARTS, (float(v) for v in self._profile), strict=False))
        out["calls"] = float(self._profile[len(PROFILE_PARTS)])
        out["qp_iterations"] = float(self._profile[len(PROFILE_PARTS) + 1])
        return out


def native_source(horizon_steps: int, slots: int, observed_slots: int, tail_size: int) -> str:
    header = (f"\n/* ---- agent/nmpc_native_step.c ---- */\n#define NMPC_N {horizon_steps}\n"
              f"#define NMPC_K {slots}\n#define NMPC_M {observed_slots}\n"
              f"#define NMPC_TAIL {tail_size}\n#define NMPC_NG 0\n"
              f"#define NMPC_NSEP {horizon_steps * (slots + observed_slots)}\n"
              f"#define NMPC_NFOV {horizon_steps * slots}\n")
    return header + SOURCE.read_text()


def build_native_step(ocp: OcpFunctions, settings: StepSettings, options: CompileOptions,
                      cache_dir: Path | None) -> tuple[NativeStep, CompiledFunctions] | None:
    """The native step and the library's CasADi functions, or None (logged once)."""
    include = casadi_dir() / "include"
    if not options.enabled or not (include / "hpipm_d_ocp_qp_ipm.h").exists():
        if options.enabled:
            _warn_once("no HPIPM headers in %s: the NMPC step runs through CasADi (slower)",
                       include)
        return None
    s = ocp.structure
    source = native_source(s.horizon_steps, s.slots, s.observed_slots, settings.weight_tail.size)
    lib_dir = str(casadi_dir())
    link = (f"-I{include}", f"-L{lib_dir}", f"-Wl,-rpath,{lib_dir}", "-lhpipm", "-lblasfeo")
    build = compile_cached([ocp.qp_data, ocp.objective, ocp.rollout, ocp.soft_constraints],
                           "nmpc_native", options,
                           cache_dir, extra_source=source, link_flags=link)
    if not build.compiled or build.library is None:
        return None
    try:
        step = NativeStep(build.library, settings, s.horizon_steps, s.slots, s.observed_slots)
    except (OSError, RuntimeError, AttributeError) as exc:
        _warn_once("the native NMPC step did not load (%s): the step runs through CasADi", exc)
        return None
    return step, build


def fill_raw(raw: np.ndarray, layout: RawLayout, q: object, v: object, bearings: object,
             desired: object, weights: object, d_hat: object, v_d: object, v_f: object,
             v_n: object | None, yaw_rate: float) -> Mapping[str, slice]:
    """Own-slot part of the raw buffer; raises ValueError/TypeError on wrong shapes."""
    sl = layout.slices()
    k = layout.slots
    raw[sl["q"]] = np.asarray(q, float).reshape(4)
    raw[sl["v"]] = np.asarray(v, float).reshape(3)
    raw[sl["bearings"]] = np.asarray(bearings, float).reshape(3 * k)
    raw[sl["desired"]] = np.asarray(desired, float).reshape(3 * k)
    raw[sl["weights"]] = np.asarray(weights, float).reshape(k)
    raw[sl["d_hat"]] = np.asarray(d_hat, float).reshape(k)
    raw[sl["v_d"]] = np.asarray(v_d, float).reshape(3)
    vf = np.asarray(v_f, float).reshape(3)
    raw[sl["v_f"]] = vf
    raw[sl["v_n"]] = (np.tile(vf, k) if v_n is None
                      else np.asarray(v_n, float).reshape(3 * k))
    raw[sl["yaw_rate"]] = float(yaw_rate)
    return sl

