"""Parameter identification: many recordings at once, simulated readings vs readings.

:func:`fit` adjusts the free physical parameters (shared by all recordings) and the
initial-state unknowns of each recording (see :mod:`pendulum_twin.data.experiment`); the
work is in three modules beside this one:

* :mod:`.problem`: the stacked least-squares problem (:class:`~.problem.Problem`: the
  weighted residuals of every recording, the Jacobian by forward differences as one
  compiled batch);
* :mod:`.stages`: the starting points screened, then the staged
  ``scipy.optimize.least_squares`` runs and the initial states;
* :mod:`.identifiability`: the 1-sigma uncertainties (Newey-West) and which combinations
  the data determine.

:data:`FIXED_NOTE` lists what the fit keeps fixed and why.  This module holds the entry
points: :func:`fit`, :func:`fit_paths` (what ``pendulum-twin fit`` does: the file loop),
:func:`unique_recordings`, and the :class:`FitResult` they return.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..data.experiment import Experiment, prepare_all
from ..data.recording import Recording, load_recording
from ..data.segments import segment
from ..data.segments import summary as segments_summary
from ..errors import ParameterError, RecordingError
from ..physics.params import Params
from ..progress import progress_bar
from ._blas import blas_threads
from .free import DEFAULT_FREE, EQ_LENGTH, check_free, default_free, needs_pulses
from .guess import candidate_starts, guess_params, kind_of, starting_point
from .identifiability import _judge
from .problem import DRIFT_NAMES
from .stages import _add_session_factors, _staged, _step

FIXED_NOTE = (
    "pendulum.viscous fixed at 0 unless freed (see PENDULUM_FREE; freed by default where the given parameters "
    "have one: identify.free.default_free); pendulum.mass fixed (motion determines "
    "only m l-ratios: the fit reports J_p/(m l) and friction/(m l), not m); pendulum.length = 3/4 of the "
    "equivalent length (a uniform rod) and pendulum.inertia = m l^2/3 follow it; drive.pulley_radius fixed "
    "at 0.05 m with motor.resistance, motor.inertia, motor.viscous, motor.inductance, drive.bridge_drop "
    "(0), drive.bridge_resistance (0 unless freed: identify.free.DRIVE_SPLIT_FREE) and cart.viscous (the pulses fix the drive per effective mass: stall force, back-EMF damping, dry "
    "friction; with J/r^2 << M only k/r enters, so motor.k carries it, and cart.mass the time constant); "
    "world.g, drive.supply_voltage and the track fixed (known); the sensors as the sources above say; "
    "sensors.accel_delay scanned.")


@dataclass
class FitResult:
    """Outcome of :func:`fit`.

    success / message : whether the fit converged to a determined result, and why not:
        least_squares did not converge (the last stage stopped at ``max_nfev``), the
        values are not physical, or the fit is degenerate (:data:`DEGENERATE`: the
        recording's cart moves and the twin's does not, a free parameter the data do not
        determine, an uncertainty of exactly 0).
    params : the fitted parameter set; free : the names fitted; values, sd : their values
    and 1-sigma uncertainties (nan when not determined); cost : least_squares' final cost
    (1/2 sum of the robust loss of the weighted residuals); per_recording :
    :class:`~.problem.RecordingError_` per recording; identifiable : text on which combinations the
    data determine; fixed : what was kept fixed and why; seconds : wall time;
    n_evaluations : rigs simulated over every stage (each least-squares evaluation
    simulates one per recording, a Jacobian one per free value that moves the motion);
    sources : which starting values came from where (the user's file, a calibration, a
    guess); starts : the starting points tried and their costs; problems : the reasons
    the result is degenerate (empty when it is not).
    """

    success: bool
    message: str
    params: Params
    free: tuple
    values: np.ndarray
    sd: np.ndarray
    cost: float
    per_recording: list
    identifiable: list
    fixed: str
    seconds: float
    n_evaluations: int = 0
    correlation: np.ndarray | None = None
    sources: list = field(default_factory=list)
    starts: list = field(default_factory=list)
    problems: list = field(default_factory=list)

    def fitted_names(self) -> tuple[str, ...]:
        """The ``section.key`` fields the fit set (the equivalent length sets l and I)."""
        names = [n for n in self.free if n != EQ_LENGTH]
        if EQ_LENGTH in self.free:
            names += ["pendulum.length", "pendulum.inertia"]
        return tuple(names)

    def ratios(self) -> dict:
        """The identifiable pendulum combinations: J_p/(m l) and friction per m l."""
        p = self.params
        ml = p.pendulum.mass * p.pendulum.length
        return {"J_p/(m l) [m]": p.equivalent_length, "c_theta/(m l) [m/s]": p.pendulum.viscous / ml,
                "tau_c/(m l) [m/s^2]": p.pendulum.dry / ml, "c_d/(m l) [m]": p.pendulum.drag / ml,
                "stall force F_s = k (V_s - V_d)/(R r) [N]": p.motor.k * (p.drive.supply_voltage - p.drive.bridge_drop)
                / (p.motor.resistance * p.drive.pulley_radius),
                "back-EMF damping k^2/(R r^2) [N s/m]": p.back_emf_damping, "M_eq [kg]": p.M_eq,
                "small-swing period [s]": p.small_swing_period}

    def summary(self) -> str:
        lines = [f"fit {'converged' if self.success else 'FAILED'}: {self.message} "
                 f"(cost {self.cost:.4g}, {self.n_evaluations} rig simulations over every stage, {self.seconds:.1f} s)"]
        for n, v, s in zip(self.free, self.values, self.sd):
            lines.append(f"  {n:28s} = {v:.6g} +/- {s:.2g}")
        if self.sources:
            lines.append("  where the values came from:")
            lines += [f"    {t}" for t in self.sources]
        if len(self.starts) > 1:
            lines.append("  starting points tried:")
            lines += [f"    {t}" for t in self.starts]
        lines.append("  identifiable combinations:")
        lines += [f"    {k} = {v:.6g}" for k, v in self.ratios().items()]
        lines += [f"  {t}" for t in self.identifiable]
        lines.append("  per recording:")
        for r in self.per_recording:
            trav = "; ".join(f"{ms:+d} ms: {m:+.0f} vs {q:+.1f} counts" for ms, m, q in r.travel)
            drift = ", ".join(f"{n} {r.local[n]:.3f}" for n in DRIFT_NAMES if n in r.local)
            lines.append(f"    {r.name:44s} angle rms {r.angle_rms:.4f} rad, encoder rms {r.encoder_rms:.2f}"
                         + (f"  [{trav}]" if trav else "") + (f"  (session: {drift})" if drift else ""))
        lines.append(f"  fixed: {self.fixed}")
        return "\n".join(lines)

    def header(self) -> str:
        """Comment header for the parameter file."""
        out = [f"pendulum-twin fit: {'converged' if self.success else 'NOT converged'} ({self.message})",
               f"recordings: {', '.join(r.name for r in self.per_recording)}",
               "free parameters (value +/- 1 sigma from the Jacobian):"]
        out += [f"  {n} = {v:.6g} +/- {s:.2g}" for n, v, s in zip(self.free, self.values, self.sd)]
        if self.sources:
            out.append("where the values came from:")
            out += [f"  {t}" for t in self.sources]
        if len(self.starts) > 1:
            out.append("starting points tried:")
            out += [f"  {t}" for t in self.starts]
        out.append("identifiable combinations:")
        out += [f"  {k} = {v:.6g}" for k, v in self.ratios().items()]
        out += self.identifiable
        out.append("per-recording angle rms [rad] / encoder rms [counts]:")
        out += [f"  {r.name}: {r.angle_rms:.4f} / {r.encoder_rms:.2f}" for r in self.per_recording]
        out += ["fixed: " + self.fixed]
        return "\n".join(out)


@blas_threads(1)  # BLAS at one thread during the fit, restored after (identify/_blas.py)
def fit(recordings, free=DEFAULT_FREE, base: Params | None = None, progress: bool = True,
        max_nfev: int = 25, experiments: list[Experiment] | None = None,
        stages: tuple = (6.0, None), starts=None, sources=None, scan_delay: bool = True,
        drift: bool = False) -> FitResult:
    """Fit the free parameters to recordings (a list of :class:`Recording` or paths).

    Parameters
    ----------
    recordings : cleaned recordings or paths (ESP32 format).
    free : names to fit (``section.key`` or ``pendulum.equivalent_length``); drive names
        need a recording with a pulse (:func:`check_drive_data`).
    base : starting / fixed values (default: :func:`initial_guess`).
    progress : show a progress bar (:func:`pendulum_twin.progress.progress_bar`: tqdm, the
        optional extra 'progress', on a terminal): one step per least-squares run and
        the uncertainties, the running step and its evaluations in the postfix.
    max_nfev : the most evaluations per stage (at least 1).
    stages : seconds of each recording fitted in each stage (None: all of it).
    starts : [(label, Params), ...]: starting points to try (default: ``base`` alone;
        :func:`~pendulum_twin.identify.guess.candidate_starts` makes them); each is fitted
        through the first stage, the one with the least cost goes on.
    sources : text lines on where the values came from (reported).
    drift : per-recording session factors on the drive (motor.k) and the cart's dry friction,
        fitted beside the shared values (:func:`~.stages._add_session_factors`; the rig changes from
        one lab session to the next).
    scan_delay : scan sensors.accel_delay (:data:`~.stages.DELAY_SCAN`) on pulse recordings unless
        it is free; False keeps ``base``'s value (a parameter file's values not freed are
        kept).

    Returns a :class:`FitResult`; ``success`` is False (with the reason) when the solver
    does not converge, the result is not finite or not physical, or the fit is degenerate
    (the recording moves and the twin does not, a free parameter not determined, an
    uncertainty of exactly 0).
    """
    t_start = time.perf_counter()
    max_nfev = _check_max_nfev(max_nfev)
    recs = [r if isinstance(r, Recording) else load_recording(r) for r in recordings]
    free = check_free(free)
    check_drive_data(free, recs)
    if base is None:
        base = starts[0][1] if starts else initial_guess(recs, free=free)
    starts = list(starts) if starts else [("start", base)]
    # every simulated segment of every recording (releases, pulse clusters), each from its
    # own start; rest and a hand on the rod are not fitted
    exps = experiments or [e for r in recs for e in prepare_all(r, base)]
    if drift:
        _add_session_factors(exps, free)
    init0 = [e.local_init.copy() for e in exps]  # the measured guesses (see prepare)
    passes = list(stages) + [None]
    # one step per least-squares run (each start screened, each round of initial states,
    # each stage) and the uncertainties: a total known before the fit starts
    with progress_bar((len(starts) if len(starts) > 1 else 0) + len(passes) + 3, "fit", progress, "step") as bar:
        sol, problem, tried, chosen = _staged(exps, init0, starts, free, passes, max_nfev, bar)
        with _step(bar, "uncertainties"):
            ok, message, params, g, sd, corr, per, ident, problems = _judge(problem, sol, exps, free, base,
                                                                            max_nfev, scan_delay)
    starts_text = [f"{label}: cost {c:.4g}" + ("  <- kept" if label == chosen else "") for label, c in tried]
    if starts_text:
        starts_text.insert(0, "(the drive alone fitted on the first stage of the pulse recordings; the cheapest "
                              "went on)")
    fixed = FIXED_NOTE if scan_delay else FIXED_NOTE.replace("sensors.accel_delay scanned",
                                                             "sensors.accel_delay as given")
    return FitResult(ok, message, params, free, g, sd, float(sol.cost), per, ident, fixed,
                     time.perf_counter() - t_start, problem.n_eval, corr, list(sources or []), starts_text, problems)


def initial_guess(recordings, base: Params | None = None, free=DEFAULT_FREE) -> Params:
    """Starting values (:func:`~pendulum_twin.identify.guess.starting_point`): without
    ``base`` the lab1 preset with the built-in guesses, the sensors calibrated where the
    recordings allow, the equivalent length from the small-swing frequency, the free drive
    values from the recordings' pulses; with ``base`` its values wherever ``free`` does
    not name them."""
    return guess_params(recordings, base, free)


def _check_max_nfev(max_nfev) -> int:
    if isinstance(max_nfev, bool) or not isinstance(max_nfev, (int, np.integer)) or max_nfev < 1:
        raise ParameterError(f"max_nfev: must be a whole number of at least 1 (got {max_nfev!r})",
                             argument="max_nfev")
    return int(max_nfev)


def check_drive_data(free, recordings) -> None:
    """Refuse free drive parameters (cart, motor, drive, track, the encoder's scale) when
    no recording has a pulse: the cart then stays braked and nothing determines them."""
    drive = [n for n in free if needs_pulses(n)]
    if drive and not any(r.pulses for r in recordings):
        raise ParameterError(
            f"free: {', '.join(drive)} {'needs' if len(drive) == 1 else 'need'} a recording with a pulse (the drive "
            "moves the cart only in a pulse recording; "
            + ", ".join(r.name for r in recordings) + " " + ("has" if len(recordings) == 1 else "have")
            + " none): add a pulse recording or fit only the pendulum (pendulum.*, sensors.accel_*)",
            argument="free")


#: The file a recordings folder lists its recordings and tape readings in
#: (:func:`pendulum_twin.estimate.calibration.load_manifest`): not itself a recording.
MANIFEST = "manifest.csv"


def unique_recordings(paths, log=print) -> list:
    """The recordings with each file once: the same file named twice, or through a link or
    another path, would count twice; each repeat is reported through ``log`` (to stderr).
    A folder's ``manifest.csv`` (what ``fit DIR/*.csv`` picks up) is left out, and said so
    once: it is read as the manifest of the recordings beside it, not as a recording."""
    seen, unique = {}, []
    for path in paths:
        if os.path.basename(os.fspath(path)) == MANIFEST:
            log(f"{path}: the manifest of the recordings beside it (their tape readings calibrate the "
                "encoder), not a recording: left out of the recordings", file=sys.stderr)
            continue
        key = os.path.realpath(path)
        if key in seen:
            log(f"{path}: the same file as {seen[key]}; read once", file=sys.stderr)
            continue
        seen[key] = path
        unique.append(path)
    return unique


def fit_paths(paths, free=None, base: Params | None = None, strict: bool = False, progress: bool = True,
              max_nfev: int = 25, log=print, base_label: str | None = None, guess: bool = True,
              drift: bool = False) -> FitResult:
    """What ``pendulum-twin fit`` does: load, sort, calibrate, fit.

    Unusable files (dead sensor, unknown format, no rows) are skipped with the reason
    (``strict``: raised); the reader's notes on each file (rows dropped, masked, gaps
    flagged) are logged; hand-rotation files calibrate the accelerometer, a manifest
    beside the files with tape readings the encoder; swings and pulse recordings are
    fitted.  ``free`` None: :func:`~.free.default_free` (:data:`DEFAULT_FREE`, or
    :data:`PENDULUM_FREE` without pulses, and the pivot's viscous term where ``base`` has
    one); drive names without a pulse recording are refused.  Recordings are cut into
    segments with the starting values (their own rod).  ``base``: the user's parameters
    (named ``base_label`` in the report): every value not freed is kept as it is (the
    sensor delay is then not scanned either), except the sensor constants the recordings
    calibrate (hand rotations, a manifest's tape readings).
    ``guess`` False: start from ``base`` as it is (no guess, one start).
    """
    max_nfev = _check_max_nfev(max_nfev)
    if free is not None:
        free = check_free(free)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = unique_recordings(paths, log)
    recs, dyn = [], []
    for path in paths:
        try:
            rec = load_recording(path)
        except RecordingError as exc:
            if strict:
                raise
            log(f"skipped {exc}", file=sys.stderr)
            continue
        for note in rec.report:
            log(f"{rec.name}: {note}")
        kind = kind_of(rec)
        recs.append(rec)
        if kind in ("swing", "pulses"):
            dyn.append(rec)
        elif kind == "x-only":
            dyn.append(rec)
            log(f"{rec.name}: the {rec.format} format has no z axis: the angle from the x axis alone, "
                "compared below 80 degrees")
        elif kind == "rest":
            log(f"skipped {rec.path}: the rod never moves", file=sys.stderr)
    if not dyn:
        raise RecordingError("no usable swing or pulse recording among " + ", ".join(map(str, paths)))
    if free is None:
        free = default_free(any(r.pulses for r in dyn), base)
    check_drive_data(free, dyn)
    start = starting_point(recs, base, free, label=base_label, guess=guess)
    # only recordings with a segment to simulate (a free swing, a pulse cluster) are fitted,
    # cut as the fit will cut them: with the starting values (the recordings' own
    # pendulum), not a preset's rod, whose swing may read as a hand's
    kept = []
    for rec in dyn:
        segs = segment(rec, start.params)
        if any(sg.kind in ("swing", "pulses") for sg in segs):
            kept.append(rec)
        else:
            log(f"skipped {rec.path}: nothing to simulate (no free swing, no pulse):\n"
                + segments_summary(rec, segs), file=sys.stderr)
    dyn = kept
    if not dyn:
        raise RecordingError("no usable swing or pulse recording among " + ", ".join(map(str, paths)))
    check_drive_data(free, dyn)
    starts = candidate_starts(start, free, dyn) if guess else [("start", start.params)]
    log(f"fitting {len(free)} parameters to {len(dyn)} recordings: " + ", ".join(r.name for r in dyn))
    return fit(dyn, free=free, base=start.params, progress=progress, max_nfev=max_nfev, starts=starts,
               sources=start.sources, scan_delay=base is None, drift=drift)
