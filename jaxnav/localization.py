"""Localization on a known map: the POMDP of thesis §4.2.2 over the robot's pose (issue 17; SPEC §1
"Belief": a belief over the pose with the map known, updated by Bayes' rule, vmapped like the env).

The POMDP {S, A, T, O, Z, R} of the thesis, for one map that the robot knows and a pose it does not:

- **S** (``Localizer.n_states``): every free grid cell (label ``FREE``; ``cell_factor`` > 1
  subdivides each map cell into that many state cells per axis) × ``n_headings`` heading
  bins. A state stands for the poses whose centre lies in its cell and whose heading lies in its bin
  (bin ``k`` covers ``[k w - w/2, k w + w/2)``, ``w = 2π / n_headings``); its *representative pose*
  is the cell centre and the bin centre. A belief is an array ``f`` [n_headings, H, W] (zero on
  occupied cells) — eq. 4.19, ``f_t(s) = Pr(s_t = s)``. The default 72 bins (5°) make every turn of
  eq. 5.12 (0, ±30, ±45, ±60°) a whole number of bins, so a noise-free turn maps a bin onto a bin;
  8 bins are too coarse (issue 17: a ±22.5° error moves a hit 6 m away by metres).
- **A**: the env's 8 actions (eq. 5.12, ``types.ACTION_NAMES``).
- **T(s, a, s')** (``motion_stencil``): the env's motion model ``world.motion`` (turn by the action's
  angle, then one step; B: one step back) with its wheel slip (``EnvParams.heading_noise``: Gaussian
  turn error, rad; ``step_noise``: Gaussian step error, a fraction of the step), discretized with the
  position uniform in the source cell and the heading uniform in the source bin. The executed heading
  φ = θ + turn + ε then has a density whose mass in each sub-interval of a bin is exact (a uniform
  convolved with a Gaussian: differences of ``G(x) = x Φ(x/σ) + σ φ(x/σ)``), so the heading-bin
  masses are exact Gaussian masses; the step length is integrated by Gauss–Hermite quadrature
  (``noise_quadrature`` nodes) and the displacement of a uniform cell by bilinear splitting (exact
  for a given φ and step), with φ at the midpoints of ``motion_quadrature`` sub-intervals per bin.
  Translation invariance makes T a stencil: ``T`` depends on the source heading, the action, the
  heading offset and the cell offset only, so the prediction is a sum of shifted arrays, not an
  [S, S] matrix. A move whose target cell is occupied or outside the map leaves the robot in its
  source cell (with the new heading): every row sums to 1. (The env ends the episode on a collision,
  and a filter starts again with the episode.)
- **Z(o | s)** (``reading_log_likelihood``): the 9 readings are independent given the pose; reading
  i is ``clip(e_i + σ n, min_range, R)`` with probability ``1 - p_dropout - p_outlier``, where e_i
  is the exact noise-free reading from the representative pose (``sensors.cast``, the env's rays:
  metres from the rim, capped at R; with ``z_subsamples`` = z > 1, Z of a state is the mean of
  this likelihood over z³ poses evenly inside the cell and the bin), ``R`` with probability ``p_dropout`` (the env's
  ``sensor_dropout``) and uniform on [min_range, R] with probability ``p_outlier`` (what the map does
  not hold: moving discs, and the rest of the discretization error). So a reading has a density on
  (min_range, R) and point masses at min_range and at R; a reading at an end is scored by its
  probability, one inside by its density (a consistent likelihood: every state is scored on the same
  measure). σ = sqrt((sensor_noise R)² + sigma_min²) with ``sigma_min`` (default half a cell) at least
  the discretization error of a state (the true pose is up to half a cell from the representative
  one). With the Robotino IR response (``EnvParams.ir_robotino``) the Gaussian lives in volts
  (``sensors.IR_A / (d + sensors.IR_B)``, std ``sensor_noise`` volts, plus ``sigma_min`` carried
  through the response's slope), as the env draws it. Moving discs are not part of the known map.
- **The likelihood field** (``sensor_model="field"``, the fast Z): each reading's end point scored by
  ``log(p_g N(dist; 0, σ) + p_outlier / (R - min_range))``, dist = its distance to the nearest
  obstacle or border. The score is precomputed per map at ``field_factor`` samples per cell (exact
  point–box distances there) and interpolated bilinearly: 4 gathers per ray, no transcendental. A
  reading at R (no return) carries no information in this model and is left out (Thrun, Burgard,
  Fox, *Probabilistic Robotics* §6.4). With ``free_space_step`` > 0 it is scored too: a ray that read
  R saw nothing along its length, so the field's distance at points every ``free_space_step`` m
  along it (from the rim to R - ``free_space_margin``) should stay clear; its score is
  ``log(ε + (1 - ε) min(1, d_min / free_space_margin))``, d_min the least of those distances (each
  the field's nearest sample: one gather, not four) and
  ε = p_dropout + p_outlier (>= 1e-3): ~log ε for a pose whose ray would have hit a wall, 0 for one
  whose ray runs clear (the exact-ray model's ``p_dropout + p_g (1 - Φ((R - e)/σ))``, thresholded).
  A sample inside a box has distance 0, so a wall at least ``free_space_step`` thick that the ray
  crosses is always found.

The filters:

- **Histogram filter** (``Localizer.update``): the exact belief update of eq. 4.20,
  ``f_{t+1}(s) = Z(o_{t+1}, s, a_t) Σ_{s'} T(s', a_t, s) f_t(s') /
  Σ_{s''} Z(o_{t+1}, s'', a_t) Σ_{s'} T(s', a_t, s'') f_t(s')``, i.e. ``f_{t+1} = τ(f_t, a_t, o_{t+1})``
  (eq. 4.21), on the full state grid, in log space for the likelihood (no underflow with 9 rays).
  ``Localizer.observation_probability`` is eq. 4.22, ``Pr(o | f_t, a_t) = Σ_s Σ_{s'} f_t(s)
  T(s, a_t, s') Z(o, s', a_t)``. Unbatched; ``jax.vmap`` over robots (each with its own map).
- **Particle filter** (``Localizer.pf_step``, Monte Carlo localization, thesis §4.4.2): continuous
  poses moved by ``world.motion`` itself (the same blocked-move rule: a particle whose new cell is
  occupied or outside stays), weighted by the same reading model (exact rays from the particle's
  pose, or the likelihood field), resampled systematically when the effective sample size falls
  below ``resample_threshold`` × particles. For global localization on large maps (the full-size
  families, benchmarks/localization.py ``--full-size``): ``global_particles`` (the uniform prior
  sampled from a larger pool by the first reading), ``min_ess`` (tempering), ``inject_pool`` (the
  kidnap term carried by poses drawn by the readings), ``p_kidnap_localized``, ``box_poses`` (a
  bounded prior) and ``particle_estimate`` (the densest window's mean, O(P + HW)).

Eq. 4.23/4.25 (the belief reward ``r(f, a) = Σ_s f(s) R(s, a)``) is ``expected_value``; acting on a
belief (most-likely state, QMDP) is ``jaxnav.planners.qmdp``. Everything built from a Map is pure
and vmaps over maps; the ``Localizer`` holds only host-side constants (the T stencil, the noise
levels) and reads ``EnvParams`` on the host, so it must be built from concrete params.
"""
from __future__ import annotations

import dataclasses
from typing import Any
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.scipy.special import ndtr

from jaxnav import geometry, sensors, world
from jaxnav.env import EnvWrapper
from jaxnav.checks import checker, fail_unless
from jaxnav.types import ACTION_STEP_SIGN, ACTION_TURNS_DEG, FREE, NUM_ACTIONS, Discs, EnvParams, EnvStateView, Map

SENSOR_MODELS = ("rays", "field")
_LOG_FLOOR = 1e-30  # floor of a probability before its log (an impossible reading is very unlikely, not -inf)
_AT_END = 1e-5  # a reading within this fraction of R of min_range / R is at that end (its point mass)


@dataclasses.dataclass(frozen=True)
class LocalizationConfig:
    """Settings of the pose POMDP (static: hashable, read on the host).

    n_headings: heading bins of a state (bin k centred on k·360°/n_headings); 72 = 5° bins, so the
      turns of eq. 5.12 are whole bins. Tests use 4.
    sensor_model: ``"rays"`` (exact raycast from each state, the reference) or ``"field"``
      (likelihood field, the fast model).
    sigma_min: smallest std of a reading's Gaussian (m), at least the discretization error of a
      state; None = half a state cell (``0.5 × resolution / cell_factor``). Combined with the env's sensor noise in
      quadrature.
    p_outlier: probability that a reading is uniform on [min_range, R] (unmodelled obstacles).
    p_dropout: probability that a ray returns nothing (reads R); None = ``EnvParams.sensor_dropout``.
    motion_quadrature: sub-intervals of a heading bin at whose midpoints T places the executed
      heading (the heading masses themselves are exact); >= 1.
    noise_quadrature: Gauss–Hermite nodes for the step-length noise (used when ``step_noise > 0``).
    z_subsamples: sub-poses per axis (x, y, heading) at which Z of a state is averaged: Z(o | s) =
      the mean of the reading likelihood over z³ poses evenly inside the cell and the bin (1 = the
      representative pose only). The belief is uniform within a state, so the average is the
      state's likelihood; the centre alone is off where the readings change within a cell (9 rays
      locate a pose to well under a cell), by a total variation of ~0.5 against a particle filter
      on 1 m cells and 10° bins (tests/test_localization.py). Costs z³ × the table and the work.
    cell_factor: state cells per map cell, per axis (1: a state per map cell; 2: 0.5 m states on
      1 m cells). The histogram's belief is uniform within a state cell, so finer state cells follow
      a sharp belief better, at cell_factor² the states.
    field_factor: samples of the likelihood field per map cell (per axis).
    resample_threshold: the particle filter resamples when the effective sample size is below this
      fraction of the particles (1.0 = every step, 0.0 = never).
    p_kidnap: probability per step that the robot is carried to a pose uniform over S (the kidnapped
      robot): T becomes (1 - p_kidnap) T + p_kidnap U, rows still summing to 1, so a belief sure of a
      wrong pose keeps mass everywhere and can recover; the particle filter redraws that share of its
      particles uniformly (random particle injection). 0 = the plain motion model.
    min_ess: adaptive tempering of the particle filter's likelihood (0 = off, the plain Bayes
      update): each reweighting raises Z(o | pose) to the largest β ≤ 1 whose weights keep an
      effective sample size ≥ min_ess × particles (bisection on log2 β, 2^-12 ≤ β). A sharp reading
      (noise-free rays) against a sparse cloud (global localization: a few particles per m² × 360°)
      would otherwise put the whole weight on the few particles that match best, wrong ones included,
      and the resampling keeps only those; tempered, the particles near the true pose survive until
      the following readings single them out. The filter is then conservative (a broader posterior)
      while the cloud is sparse, and β returns to 1 once it concentrates. Particles only.
    inject_pool, inject_count: the particle filter's kidnap term driven by the readings (with
      ``p_kidnap`` > 0 and ``inject_pool`` > 0; 0 = the uniform redraw): the posterior under
      T' = (1 - p) T + p U is Z ⊙ [(1 - p) T f + p U]; the particles carry the first part (weights
      (1 - p) w_i Z(x_i)), and the second, of mass p ∫ U Z ≈ p × the mean Z over ``inject_pool``
      poses uniform over S, is carried by ``inject_count`` (0: inject_pool // 8) of those poses drawn
      by their Z. The P + K weighted particles are then resampled to P every step. A uniform redraw
      lands near the true pose and heading once in ~10^6 draws on a 120 m map; drawn by the readings,
      the injected poses are the ones the current scan supports (Thrun et al., *Probabilistic
      Robotics* §8.3.5, with a sensor-driven proposal as in Mixture-MCL). Particles only.
    free_space_step, free_space_margin: the likelihood field's free-space score of a reading at R
      (module docstring; m; 0 = off: a reading at R scores 0, as before). ~``(R - margin) / step``
      lookups more per ray at R.
    p_kidnap_localized: the readings-driven kidnap term's p while the particles are localized (at
      least ``localized_mass`` of the weight within ``localized_radius`` m of ``particle_estimate``;
      None = ``p_kidnap`` always). A high p speeds the global search (the true pose keeps being
      proposed), but while tracking through readings that say little (open space: the field scores
      every pose alike) it drains p of the weight a step into poses the next readings may happen to
      favour; a lost cloud still hands its weight to the injected poses whatever p is, since its Z
      falls far below the pool's (Augmented MCL's adaptivity, without its running averages).
    """

    n_headings: int = 72
    sensor_model: str = "rays"
    sigma_min: float | None = None
    p_outlier: float = 0.02
    p_dropout: float | None = None
    motion_quadrature: int = 8
    noise_quadrature: int = 5
    z_subsamples: int = 1
    cell_factor: int = 1
    field_factor: int = 2
    resample_threshold: float = 0.5
    p_kidnap: float = 0.0
    min_ess: float = 0.0
    inject_pool: int = 0
    inject_count: int = 0
    p_kidnap_localized: float | None = None
    localized_radius: float = 2.0
    localized_mass: float = 0.5
    free_space_step: float = 0.0
    free_space_margin: float = 0.25

    def validate(self) -> "LocalizationConfig":
        need = checker(self, "LocalizationConfig.")
        is_int = lambda v: isinstance(v, int) and not isinstance(v, bool)
        need(is_int(self.n_headings) and self.n_headings >= 1, "n_headings", "integers >= 1 (default 72)")
        need(self.sensor_model in SENSOR_MODELS, "sensor_model", "'rays', 'field'")
        need(self.sigma_min is None or (isinstance(self.sigma_min, (int, float)) and self.sigma_min > 0
                                        and math.isfinite(self.sigma_min)), "sigma_min", "None or floats > 0")
        need(isinstance(self.p_outlier, (int, float)) and 0.0 <= self.p_outlier < 1.0, "p_outlier", "floats in [0, 1)")
        need(self.p_dropout is None or (isinstance(self.p_dropout, (int, float)) and 0.0 <= self.p_dropout < 1.0),
             "p_dropout", "None or floats in [0, 1)")
        for name in ("motion_quadrature", "noise_quadrature", "z_subsamples", "cell_factor", "field_factor"):
            need(is_int(getattr(self, name)) and getattr(self, name) >= 1, name, "integers >= 1")
        need(isinstance(self.resample_threshold, (int, float)) and 0.0 <= self.resample_threshold <= 1.0,
             "resample_threshold", "floats in [0, 1]")
        need(isinstance(self.p_kidnap, (int, float)) and 0.0 <= self.p_kidnap < 1.0, "p_kidnap", "floats in [0, 1)")
        need(isinstance(self.min_ess, (int, float)) and 0.0 <= self.min_ess < 1.0, "min_ess", "floats in [0, 1)")
        for name in ("inject_pool", "inject_count"):
            need(is_int(getattr(self, name)) and getattr(self, name) >= 0, name, "integers >= 0")
        need(self.p_kidnap_localized is None or (isinstance(self.p_kidnap_localized, (int, float))
                                                 and 0.0 < self.p_kidnap_localized < 1.0),
             "p_kidnap_localized", "None or floats in (0, 1)")
        need(isinstance(self.localized_radius, (int, float)) and self.localized_radius > 0, "localized_radius",
             "floats > 0")
        need(isinstance(self.localized_mass, (int, float)) and 0.0 < self.localized_mass <= 1.0, "localized_mass",
             "floats in (0, 1]")
        need(isinstance(self.free_space_step, (int, float)) and self.free_space_step >= 0.0
             and math.isfinite(self.free_space_step), "free_space_step", "floats >= 0 (m; 0 = off)")
        need(isinstance(self.free_space_margin, (int, float)) and self.free_space_margin > 0.0, "free_space_margin",
             "floats > 0 (m)")
        return self


# ---------------------------------------------------------------------------------------------
# T: the motion stencil (host-side NumPy, float64)
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MotionStencil:
    """T of the pose POMDP as a stencil (see the module docstring).

    ``w_source[a, k, jj, dr + d, dc + d]`` = T(state (k, cell c), a, state (k + j_min[a] + jj mod n,
    cell c + (dr, dc))) before the blocked-move rule, for every cell c; rows (a, k) sum to 1.
    ``w_target[a, jj, dr + d, dc + d, k']`` is the same weight indexed by the target heading k'
    (source heading k' - j_min[a] - jj mod n), what the shifted-array prediction multiplies by.
    ``offsets[jj]``: the (dr, dc) cell offsets whose weight is nonzero for some action at that jj.
    """

    n_headings: int
    j_min: np.ndarray  # int [8]: smallest heading offset (bins) of each action
    d: int  # cell offsets run over -d..d
    w_source: np.ndarray  # float64 [8, n, J, 2d+1, 2d+1]
    w_target: np.ndarray  # float32 [8, J, 2d+1, 2d+1, n]
    offsets: tuple  # per jj: tuple of (dr, dc)


def _g(x: np.ndarray, sigma: float) -> np.ndarray:
    """∫_{-inf}^{x} Φ(t / σ) dt (σ > 0), max(x, 0) for σ = 0."""
    if sigma <= 0.0:
        return np.maximum(x, 0.0)
    from scipy.special import ndtr as phi_cdf  # host-side only
    return x * phi_cdf(x / sigma) + sigma * np.exp(-0.5 * (x / sigma) ** 2) / math.sqrt(2.0 * math.pi)


def heading_cdf(x: np.ndarray, width: float, sigma: float) -> np.ndarray:
    """P(φ <= x) for φ = u + σ n, u uniform on [-width/2, width/2], n ~ N(0, 1) (the executed heading
    relative to the turned bin centre)."""
    return (_g(x + width / 2.0, sigma) - _g(x - width / 2.0, sigma)) / width


@functools.lru_cache(maxsize=None)
def motion_stencil(n_headings: int, resolution: float, step_length: float, heading_noise: float,
                   step_noise: float, motion_quadrature: int = 8, noise_quadrature: int = 5) -> MotionStencil:
    """T of eq. 4.20 for the env's motion (eq. 5.12 with wheel slip, ``world.motion``) as a stencil
    (see the module docstring and ``MotionStencil``). Host-side NumPy, cached."""
    n, q = int(n_headings), int(motion_quadrature)
    w = 2.0 * math.pi / n
    sig_h, sig_s = float(heading_noise), float(step_noise)
    if sig_s > 0.0:
        xs, ws = np.polynomial.hermite_e.hermegauss(int(noise_quadrature))
        ws = ws / ws.sum()
    else:
        xs, ws = np.zeros(1), np.ones(1)
    # Heading offsets (bins, relative to the turned source bin) with mass: |offset| <= 1/2 + 7σ/w.
    reach = int(math.ceil(0.5 + 7.0 * sig_h / w)) if sig_h > 0 else 1
    sub = (np.arange(q) + 0.5) / q - 0.5  # sub-interval midpoints within a bin (bins)
    per_action = []
    for a in range(NUM_ACTIONS):
        turn = math.radians(ACTION_TURNS_DEG[a]) / w  # bins
        sign = ACTION_STEP_SIGN[a]
        base = math.floor(turn + 0.5)
        jb = np.arange(base - reach - 1, base + reach + 2)  # candidate target offsets j (bins)
        # Sub-interval [lo, hi] of target bin j, relative to the turned centre k + turn (bins).
        lo = (jb[:, None] - 0.5 + (np.arange(q) / q)[None, :]) - turn
        mass = (heading_cdf((lo + 1.0 / q) * w, w, sig_h) - heading_cdf(lo * w, w, sig_h))  # [nj, q]
        mass = np.where(mass > 1e-12, mass, 0.0)
        keep = mass.sum(axis=1) > 0
        jb, mass = jb[keep], mass[keep]
        mass = mass / mass.sum()
        per_action.append((jb, mass, sign))
    j_min = np.array([p[0][0] for p in per_action], np.int64)
    n_j = max(len(p[0]) for p in per_action)
    d = max(1, int(math.ceil(step_length * (1.0 + np.abs(xs).max() * sig_s) / resolution)))  # farthest cell offset
    nd = 2 * d + 1
    w_src = np.zeros((NUM_ACTIONS, n, n_j, nd, nd))
    for a, (jb, mass, sign) in enumerate(per_action):
        for jj, j in enumerate(jb):
            for k in range(n):
                phi = (k + j - 0.5 + (np.arange(q) + 0.5) / q) * w  # [q] sub-interval midpoints (rad)
                step = sign * step_length * (1.0 + sig_s * xs)  # [g]
                dx = np.round(step[None, :] * np.cos(phi)[:, None] / resolution, 9)  # [q, g] cells
                dy = np.round(step[None, :] * np.sin(phi)[:, None] / resolution, 9)
                wt = mass[jj][:, None] * ws[None, :]  # [q, g]
                ix, iy = np.floor(dx).astype(int), np.floor(dy).astype(int)
                fx, fy = dx - ix, dy - iy
                for cx, wx in ((ix, 1.0 - fx), (ix + 1, fx)):
                    for cy, wy in ((iy, 1.0 - fy), (iy + 1, fy)):
                        wc = wt * wx * wy
                        inside = (np.abs(cx) <= d) & (np.abs(cy) <= d)
                        assert np.all(inside | (wc == 0.0)), "motion_stencil: a cell offset beyond d"
                        np.add.at(w_src[a, k, jj], (np.clip(cy, -d, d) + d, np.clip(cx, -d, d) + d),
                                  np.where(inside, wc, 0.0))
    w_src = np.where(w_src > 1e-12, w_src, 0.0)
    w_src /= w_src.sum(axis=(2, 3, 4), keepdims=True)
    w_tgt = np.zeros((NUM_ACTIONS, n_j, nd, nd, n))
    for a in range(NUM_ACTIONS):
        for jj in range(n_j):
            src = (np.arange(n) - j_min[a] - jj) % n  # source heading of each target heading
            w_tgt[a, jj] = np.moveaxis(w_src[a, src, jj], 0, -1)
    offsets = tuple(tuple((int(r) - d, int(c) - d) for r, c in zip(*np.nonzero(np.any(w_tgt[:, jj] > 0, axis=(0, 3)))))
                    for jj in range(n_j))
    return MotionStencil(n_headings=n, j_min=j_min, d=d, w_source=w_src, w_target=w_tgt.astype(np.float32),
                         offsets=offsets)


# ---------------------------------------------------------------------------------------------
# Z: the reading model
# ---------------------------------------------------------------------------------------------
def _normal_pdf(x):
    return jnp.exp(-0.5 * x * x) * (1.0 / math.sqrt(2.0 * math.pi))


@dataclasses.dataclass(frozen=True)
class ReadingModel:
    """The per-ray reading model of Z (module docstring): mixture weights, σ and the range."""

    sigma: float  # std of the Gaussian part (m; volts in IR mode: the sensor's std in volts)
    sigma_min: float  # discretization std (m), carried through the IR slope in IR mode
    p_dropout: float
    p_outlier: float
    min_range: float
    max_range: float
    ir: bool = False

    @property
    def p_gauss(self) -> float:
        return 1.0 - self.p_dropout - self.p_outlier

    def _gauss_cdf(self, x, e):
        """P(Gaussian part <= x) before the clip, given the noise-free reading e."""
        if not self.ir:
            return ndtr((x - e) / self.sigma)
        ve, vx, s = self._volts(e), self._volts(x), self._sigma_v(e)
        return ndtr((ve - vx) / s)  # the reading grows as the voltage falls

    @staticmethod
    def _volts(d):
        return sensors.IR_A / (d + sensors.IR_B)

    def _sigma_v(self, e):
        slope = sensors.IR_A / (e + sensors.IR_B) ** 2
        return jnp.sqrt(self.sigma ** 2 + (slope * self.sigma_min) ** 2)

    def log_likelihood(self, z: jax.Array, e: jax.Array) -> jax.Array:
        """log p(z | e) per ray (broadcast): a probability at min_range or R, a density inside."""
        lo, hi = self.min_range, self.max_range
        width = hi - lo
        pg = self.p_gauss
        at_hi = z >= hi - _AT_END * hi
        at_lo = (z <= lo + _AT_END * hi) & ~at_hi
        p_hi = self.p_dropout + pg * (1.0 - self._gauss_cdf(hi, e))
        p_lo = pg * self._gauss_cdf(lo, e)
        if not self.ir:
            dens = _normal_pdf((z - e) / self.sigma) / self.sigma
        else:
            s = self._sigma_v(e)
            dens = _normal_pdf((self._volts(z) - self._volts(e)) / s) / s * sensors.IR_A / (z + sensors.IR_B) ** 2
        p_in = pg * dens + self.p_outlier / width
        p = jnp.where(at_hi, p_hi, jnp.where(at_lo, p_lo, p_in))
        return jnp.log(jnp.maximum(p, _LOG_FLOOR))

    def bin_probs(self, e: jax.Array, edges: jax.Array) -> jax.Array:
        """P(reading in bin b | e) [..., B] for bins [edges[b], edges[b+1]) (the last one closed),
        edges[0] = min_range, edges[-1] = R: the point masses fall in the end bins; sums to 1."""
        edges = jnp.asarray(edges, jnp.float32)
        cdf = self._gauss_cdf(edges[1:-1], e[..., None])
        lead = e.shape
        cdf = jnp.concatenate([jnp.zeros(lead + (1,)), cdf, jnp.ones(lead + (1,))], axis=-1)
        width = self.max_range - self.min_range
        mass = self.p_gauss * jnp.diff(cdf, axis=-1) + self.p_outlier * jnp.diff(edges) / width
        return mass.at[..., -1].add(self.p_dropout)

    def field_log_likelihood(self, z: jax.Array, dist: jax.Array) -> jax.Array:
        """Likelihood-field log score per ray: ``dist`` = distance from the end point to the nearest
        obstacle; a reading at R scores 0 (no information in this model)."""
        sigma = math.sqrt(self.sigma ** 2 + self.sigma_min ** 2) if self.ir else self.sigma
        p = self.p_gauss * _normal_pdf(dist / sigma) / sigma + self.p_outlier / (self.max_range - self.min_range)
        return jnp.where(z >= self.max_range * (1.0 - _AT_END), 0.0, jnp.log(jnp.maximum(p, _LOG_FLOOR)))


def reading_model(params: EnvParams, cfg: LocalizationConfig) -> ReadingModel:
    """The ``ReadingModel`` of ``params``' sensor (noise, dropout, IR response) under ``cfg``."""
    res, r_max = float(params.resolution) / cfg.cell_factor, float(params.max_range)
    sigma_min = 0.5 * res if cfg.sigma_min is None else float(cfg.sigma_min)
    p_drop = float(params.sensor_dropout) if cfg.p_dropout is None else float(cfg.p_dropout)
    fail_unless(p_drop + cfg.p_outlier < 1.0,
                f"p_dropout={p_drop!r} + LocalizationConfig.p_outlier={cfg.p_outlier!r}: allowed values sum to < 1")
    if params.ir_robotino:
        sigma = max(float(params.sensor_noise), 1e-6)  # volts
    else:
        sigma = math.sqrt((float(params.sensor_noise) * r_max) ** 2 + sigma_min ** 2)
    return ReadingModel(sigma=sigma, sigma_min=sigma_min, p_dropout=p_drop, p_outlier=float(cfg.p_outlier),
                        min_range=float(params.min_range), max_range=r_max, ir=bool(params.ir_robotino))


def reading_log_likelihood(z: jax.Array, e: jax.Array, model: ReadingModel) -> jax.Array:
    """log Z of one or more readings ``z`` given noise-free readings ``e`` (broadcast), per ray."""
    return model.log_likelihood(z, e)


# ---------------------------------------------------------------------------------------------
# Per-map model and beliefs
# ---------------------------------------------------------------------------------------------
@struct.dataclass
class PoseModel:
    """What the filters need of one known map (``Localizer.model``); vmaps over maps."""

    map: Map
    free: jax.Array  # bool [H, W]: the cells of S (label FREE)
    free_to: jax.Array  # float32 [2d+1, 2d+1, H, W]: 1 where the cell at offset (dr, dc) is free (0 outside)
    # float32 [n_headings, H, W, z³, n_rays]: noise-free readings of each state's sub-poses ([0, 0, 0, z³, n] if not built)
    expected: jax.Array
    field: jax.Array  # float32 [H·f + 1, W·f + 1]: distance to the nearest obstacle or border at the field samples (m)
    # float32 [H·f + 1, W·f + 1]: the likelihood field, log(p_g N(field; 0, σ) + p_out / (R - min_range))
    field_ll: jax.Array


@struct.dataclass
class Particles:
    """A particle belief of one robot (Monte Carlo localization)."""

    pos: jax.Array  # float32 [P, 2] (m)
    theta: jax.Array  # float32 [P] (rad, in [-pi, pi))
    weight: jax.Array  # float32 [P], sums to 1


def _no_discs() -> Discs:
    z = jnp.zeros((0,), jnp.float32)
    return Discs(pos=jnp.zeros((0, 2), jnp.float32), vel=jnp.zeros((0, 2), jnp.float32), radius=z,
                 active=jnp.zeros((0,), bool))


def _shift(x: jax.Array, dr: int, dc: int) -> jax.Array:
    """y[..., r, c] = x[..., r - dr, c - dc], zero where that is outside (static offsets)."""
    h, w = x.shape[-2:]
    pad = [(0, 0)] * (x.ndim - 2) + [(max(dr, 0), max(-dr, 0)), (max(dc, 0), max(-dc, 0))]
    xp = jnp.pad(x, pad)
    r0, c0 = max(-dr, 0), max(-dc, 0)
    return xp[..., r0:r0 + h, c0:c0 + w]


def _normalized(p: jax.Array) -> jax.Array:
    total = jnp.sum(p)
    return p / jnp.where(total > 0, total, 1.0)


class Localizer:
    """The pose POMDP of one env profile (module docstring): T, Z, the histogram and particle filters.

    ``loc = Localizer(env_params, LocalizationConfig())`` on the host (concrete params); then
    ``model = loc.model(map)`` (jit/vmap over maps), ``f = loc.uniform_prior(model)``,
    ``f = loc.update(model, f, action, readings)`` per step (eq. 4.20), ``loc.correct(model, f,
    readings)`` for the first observation. ``readings`` are the env's 9 range readings in metres
    (``obs[:num_rays] * max_range``). All methods are pure and unbatched: vmap over robots.
    """

    def __init__(self, params: EnvParams, cfg: LocalizationConfig = LocalizationConfig()):
        self.cfg = cfg.validate()
        try:
            res, step = float(params.resolution), float(params.step_length)
            float(params.max_range), float(params.robot_radius)
        except (TypeError, jax.errors.ConcretizationTypeError) as e:
            raise ValueError("Localizer(params): EnvParams.resolution/step_length/max_range/robot_radius must be "
                             "concrete numbers (build the Localizer outside jit)") from e
        self.params = params
        self.n_headings = cfg.n_headings
        self.bin_width = 2.0 * math.pi / cfg.n_headings
        self.cell = res / cfg.cell_factor  # state cell size (m)
        self.stencil = motion_stencil(cfg.n_headings, self.cell, step, float(params.heading_noise),
                                      float(params.step_noise), cfg.motion_quadrature, cfg.noise_quadrature)
        self.readings = reading_model(params, cfg)

    # -- states ------------------------------------------------------------------------------
    @property
    def headings(self) -> jax.Array:
        """Bin-centre headings [n_headings] (rad, wrapped to [-pi, pi))."""
        return world.wrap_angle(jnp.arange(self.n_headings, dtype=jnp.float32) * jnp.float32(self.bin_width))

    def centres(self, shape) -> tuple[jax.Array, jax.Array]:
        """Cell-centre coordinates: x [1, W] and y [H, 1] (m)."""
        h, w = shape
        res = self.cell
        x = (jnp.arange(w, dtype=jnp.float32) + 0.5) * res
        y = (jnp.arange(h, dtype=jnp.float32) + 0.5) * res
        return x[None, :], y[:, None]

    def n_states(self, m: Map) -> jax.Array:
        """|S|: free state cells × headings."""
        return jnp.sum(m.grid == FREE) * self.cfg.cell_factor ** 2 * self.n_headings

    def free_cells(self, m: Map) -> jax.Array:
        """The state grid's free cells [H·c, W·c] (c = cell_factor): the map's FREE cells, subdivided."""
        free = m.grid == FREE
        c = self.cfg.cell_factor
        return free if c == 1 else jnp.repeat(jnp.repeat(free, c, axis=0), c, axis=1)

    def heading_bin(self, theta: jax.Array) -> jax.Array:
        """Bin index of a heading (bin k covers [k w - w/2, k w + w/2))."""
        return (jnp.floor(theta / self.bin_width + 0.5).astype(jnp.int32)) % self.n_headings

    def state_of(self, pos: jax.Array, theta: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(heading bin, row, col) of a pose."""
        res = self.cell
        row, col = jnp.floor(pos[1] / res).astype(jnp.int32), jnp.floor(pos[0] / res).astype(jnp.int32)
        return self.heading_bin(theta), row, col

    # -- the per-map model -------------------------------------------------------------------
    def expected_readings(self, m: Map, pos: jax.Array, theta: jax.Array) -> jax.Array:
        """Exact noise-free readings [n_rays] from a pose (the env's rays, ``sensors.cast``; m from
        the rim, clipped to [min_range, R] as ``sensors.finish_readings`` does without noise)."""
        p = self.params
        d = sensors.ray_directions(theta, p.num_rays, p.ray_fov_deg)
        t, _ = sensors.cast(pos, d, m, _no_discs(), p, reach=p.max_range + p.robot_radius)
        return jnp.maximum(jnp.clip(t - p.robot_radius, 0.0, p.max_range), p.min_range)

    def distance_field(self, m: Map) -> jax.Array:
        """Distance (m) from the field samples (every 1/field_factor cell, corners included) to the
        nearest box or the map border: [H·f + 1, W·f + 1]."""
        h, w = m.shape
        f, res = self.cfg.field_factor, float(self.params.resolution)
        xs = jnp.arange(w * f + 1, dtype=jnp.float32) * (res / f)
        ys = jnp.arange(h * f + 1, dtype=jnp.float32) * (res / f)
        size = m.size(res)

        def one(y):
            pts = jnp.stack([xs, jnp.full_like(xs, y)], -1)
            d2 = jax.vmap(lambda p: jnp.min(geometry.point_box_distance2(p, m.boxes, m.box_valid),
                                            initial=geometry.INF))(pts)
            border = jax.vmap(lambda p: geometry.point_border_distance(p, size))(pts)
            return jnp.maximum(jnp.minimum(jnp.sqrt(d2), border), 0.0)

        return jax.lax.map(one, ys)

    def field_lookup(self, field: jax.Array, pts: jax.Array) -> jax.Array:
        """Bilinear value of a field [H·f + 1, W·f + 1] at points [..., 2] (m); points outside the map
        clamp to the border. (Four scalar gathers: one gather of the 4 corners stored together ran
        ~1.5x slower on the CPU.)"""
        f, res = self.cfg.field_factor, float(self.params.resolution)
        hh, ww = field.shape
        u = jnp.clip(pts[..., 0] * (f / res), 0.0, ww - 1.0)
        v = jnp.clip(pts[..., 1] * (f / res), 0.0, hh - 1.0)
        i0 = jnp.minimum(jnp.floor(u).astype(jnp.int32), ww - 2)
        j0 = jnp.minimum(jnp.floor(v).astype(jnp.int32), hh - 2)
        fu, fv = u - i0, v - j0
        g = lambda j, i: field[j, i]
        lower = (1 - fu) * g(j0, i0) + fu * g(j0, i0 + 1)
        upper = (1 - fu) * g(j0 + 1, i0) + fu * g(j0 + 1, i0 + 1)
        return (1 - fv) * lower + fv * upper

    def field_nearest(self, field: jax.Array, pts: jax.Array) -> jax.Array:
        """The field's value at the sample nearest to each point [..., 2] (one gather; clamped to the
        map): off by at most half a sample diagonal, ~0.35 m with the default 2 samples per 1 m cell."""
        f, res = self.cfg.field_factor, float(self.params.resolution)
        hh, ww = field.shape
        i = jnp.clip(jnp.round(pts[..., 0] * (f / res)), 0, ww - 1).astype(jnp.int32)
        j = jnp.clip(jnp.round(pts[..., 1] * (f / res)), 0, hh - 1).astype(jnp.int32)
        return field[j, i]

    def model(self, m: Map, histogram: bool = True) -> PoseModel:
        """The ``PoseModel`` of map ``m``. ``histogram`` (static): build the table of noise-free
        readings of every state that the histogram filter with ``sensor_model="rays"`` scores
        (n_headings × H × W exact casts; the particle filter casts per particle instead)."""
        free = self.free_cells(m)
        h, w = free.shape
        d = self.stencil.d
        fp = jnp.pad(free, d).astype(jnp.float32)
        free_to = jnp.stack([jnp.stack([fp[d + dr:d + dr + h, d + dc:d + dc + w] for dc in range(-d, d + 1)])
                             for dr in range(-d, d + 1)])
        n_rays = self.params.num_rays
        zs = self.cfg.z_subsamples
        if histogram and self.cfg.sensor_model == "rays":
            x, y = self.centres((h, w))
            u = (np.arange(zs) + 0.5) / zs - 0.5  # sub-pose offsets (cells / bins)
            res = self.cell
            ox, oy, ot = (a.ravel() for a in np.meshgrid(u * res, u * res, u * self.bin_width, indexing="ij"))
            sub_xy = jnp.asarray(np.stack([ox, oy], -1), jnp.float32)  # [z³, 2]
            sub_t = jnp.asarray(ot, jnp.float32)  # [z³]
            pts = jnp.stack(jnp.broadcast_arrays(x, y), -1).reshape(-1, 2)

            def per_heading(theta):
                one = lambda p: jax.vmap(lambda dp, dt: self.expected_readings(m, p + dp, theta + dt))(sub_xy, sub_t)
                return jax.vmap(one)(pts).reshape(h, w, zs ** 3, n_rays)

            expected = jax.lax.map(per_heading, self.headings)
        else:
            expected = jnp.zeros((0, 0, 0, zs ** 3, n_rays), jnp.float32)
        field = self.distance_field(m)
        return PoseModel(map=m, free=free, free_to=free_to, expected=expected, field=field,
                         field_ll=self.readings.field_log_likelihood(jnp.zeros_like(field), field))

    # -- beliefs -----------------------------------------------------------------------------
    def uniform_prior(self, model: PoseModel) -> jax.Array:
        """f_0 (eq. 4.19): uniform over S (free cells × headings), [n_headings, H, W]."""
        f = jnp.broadcast_to(model.free.astype(jnp.float32), (self.n_headings,) + model.free.shape)
        return _normalized(f)

    def box_prior(self, model: PoseModel, centre: jax.Array, radius, theta=None, theta_radius=None) -> jax.Array:
        """f_0 uniform over the free cells whose centre is within ``radius`` (m) of ``centre`` and,
        if ``theta`` is given, the headings within ``theta_radius`` (rad) of it (a bounded prior)."""
        x, y = self.centres(model.free.shape)
        near = (jnp.hypot(x - centre[0], y - centre[1]) <= radius) & model.free
        hd = jnp.ones((self.n_headings,), bool) if theta is None else \
            jnp.abs(world.wrap_angle(self.headings - theta)) <= theta_radius + 1e-6
        return _normalized((hd[:, None, None] & near[None]).astype(jnp.float32))

    def point_prior(self, model: PoseModel, pos: jax.Array, theta: jax.Array) -> jax.Array:
        """f_0 all on the state of the pose (pos, theta) (a known start)."""
        k, r, c = self.state_of(pos, theta)
        return jnp.zeros((self.n_headings,) + model.free.shape, jnp.float32).at[k, r, c].set(1.0)

    def predict(self, model: PoseModel, f: jax.Array, action: jax.Array) -> jax.Array:
        """Σ_{s'} T(s', a, s) f(s') for every s: the prediction inside eq. 4.20 (and 4.22), as shifted
        arrays of the stencil; a blocked move keeps its mass in the source cell. [n_headings, H, W]."""
        st = self.stencil
        wt = jnp.asarray(st.w_target)[action]  # [J, nd, nd, n]
        j0 = jnp.asarray(st.j_min, jnp.int32)[action]
        d = st.d
        out = jnp.zeros_like(f)
        for jj, offs in enumerate(st.offsets):
            g = jnp.roll(f, j0 + jj, axis=0)  # g[k'] = f[k' - j]
            for dr, dc in offs:
                gw = g * wt[jj, dr + d, dc + d][:, None, None]
                ok = model.free_to[dr + d, dc + d]
                out = out + _shift(gw * ok, dr, dc) + gw * (1.0 - ok)
        if self.cfg.p_kidnap > 0.0:  # the kidnap term of T: a share of the mass to a uniform pose
            out = (1.0 - self.cfg.p_kidnap) * out + self.cfg.p_kidnap * jnp.sum(f) * self.uniform_prior(model)
        return out

    def log_likelihood(self, model: PoseModel, z: jax.Array, free_space: jax.Array | None = None) -> jax.Array:
        """log Z(o | s) [n_headings, H, W] of the readings ``z`` [n_rays] (m) for every state.
        ``free_space``: ``free_space_table(model)``, computed once per map (the free-space score does
        not depend on the readings, only on which rays read R): the same Z at a fraction of the work."""
        rm = self.readings
        if self.cfg.sensor_model == "rays":
            ll = jnp.sum(rm.log_likelihood(z, model.expected), axis=-1)  # [n, H, W, z³]
            if ll.shape[-1] == 1:
                return ll[..., 0]
            return jax.nn.logsumexp(ll, axis=-1) - math.log(ll.shape[-1])
        x, y = self.centres(model.free.shape)
        p = self.params
        d = jax.vmap(lambda t: sensors.ray_directions(t, p.num_rays, p.ray_fov_deg))(self.headings)  # [n, R, 2]
        reach = (z + p.robot_radius)[None, None, None, :]  # [1, 1, 1, R]
        ex = x[None, :, :, None] + reach * d[:, None, None, :, 0]
        ey = y[None, :, :, None] + reach * d[:, None, None, :, 1]
        ex, ey = jnp.broadcast_arrays(ex, ey)  # [n, H, W, R]
        ll = self.field_lookup(model.field_ll, jnp.stack([ex, ey], -1))
        at_r = 0.0
        if self.cfg.free_space_step > 0.0:
            at_r = self.free_space_table(model) if free_space is None else free_space  # [n, H, W, R]
        return jnp.sum(jnp.where(z >= rm.max_range * (1.0 - _AT_END), at_r, ll), axis=-1)

    def free_space_table(self, model: PoseModel) -> jax.Array:
        """The free-space score [n_headings, H, W, n_rays] of each state's rays as if each read R
        (``free_space_log_likelihood`` from the cell centre along the bin-centre heading's rays)."""
        x, y = self.centres(model.free.shape)
        p = self.params
        d = jax.vmap(lambda t: sensors.ray_directions(t, p.num_rays, p.ray_fov_deg))(self.headings)  # [n, R, 2]

        def per_heading(dk):  # [R, 2] -> [H, W, R]: one heading at a time (memory O(H W R k))
            origin = jnp.stack(jnp.broadcast_arrays(x, y), -1)[:, :, None, :]  # [H, W, 1, 2]
            o = jnp.broadcast_to(origin, origin.shape[:2] + dk.shape)
            return self.free_space_log_likelihood(model, o, jnp.broadcast_to(dk, o.shape))

        return jax.lax.map(per_heading, d)

    def free_space_offsets(self) -> np.ndarray:
        """Distances (m, from the robot's centre) of the free-space samples along a ray at R."""
        p, c = self.params, self.cfg
        far = float(p.max_range) - c.free_space_margin
        k = max(1, int(math.ceil(far / c.free_space_step)))
        return float(p.robot_radius) + far * np.arange(1, k + 1) / k

    def free_space_log_likelihood(self, model: PoseModel, origin: jax.Array, dirs: jax.Array) -> jax.Array:
        """The free-space score per ray [..., R] (module docstring) of rays from ``origin`` [..., R, 2]
        along ``dirs`` [..., R, 2], as if each read R (the callers use it only for the rays that did)."""
        rm, c = self.readings, self.cfg
        s = jnp.asarray(self.free_space_offsets(), jnp.float32)
        pts = origin[..., None, :] + s[:, None] * dirs[..., None, :]  # [..., R, k, 2]
        dmin = jnp.min(self.field_nearest(model.field, pts), axis=-1)
        eps = max(rm.p_dropout + rm.p_outlier, 1e-3)
        return jnp.log(eps + (1.0 - eps) * jnp.clip(dmin / c.free_space_margin, 0.0, 1.0))

    def _posterior(self, model: PoseModel, pred: jax.Array, z: jax.Array, free_space: jax.Array | None = None):
        """(f ∝ Z ⊙ pred normalized, log Σ Z ⊙ pred), stably in log space."""
        ll = jnp.where(model.free[None], self.log_likelihood(model, z, free_space), -jnp.inf)
        top = jnp.max(jnp.where(pred > 0, ll, -jnp.inf))
        top = jnp.where(jnp.isfinite(top), top, 0.0)
        post = pred * jnp.exp(ll - top)
        total = jnp.sum(post)
        f = jnp.where(total > 0, post / jnp.where(total > 0, total, 1.0), pred)
        return f, jnp.log(total) + top

    def correct(self, model: PoseModel, f: jax.Array, z: jax.Array, free_space: jax.Array | None = None) -> jax.Array:
        """Bayes' rule with the readings only (no motion): f(s) ∝ Z(o | s) f(s) (the first observation);
        ``free_space``: see ``log_likelihood``."""
        return self._posterior(model, f, z, free_space)[0]

    def update(self, model: PoseModel, f: jax.Array, action: jax.Array, z: jax.Array) -> jax.Array:
        """Eq. 4.20 / 4.21: f_{t+1} = τ(f_t, a_t, o_{t+1}) on the full state grid."""
        return self._posterior(model, self.predict(model, f, action), z)[0]

    def log_observation_probability(self, model: PoseModel, f: jax.Array, action: jax.Array, z: jax.Array) -> jax.Array:
        """log Pr(o | f_t, a_t) (eq. 4.22) of readings ``z``: a density on the reading measure
        (point masses at min_range and R, Lebesgue inside), so it integrates to 1 over o."""
        return self._posterior(model, self.predict(model, f, action), z)[1]

    def observation_probability(self, model: PoseModel, f: jax.Array, action: jax.Array, z: jax.Array) -> jax.Array:
        """Eq. 4.22: Pr(o | f_t, a_t) = Σ_s Σ_{s'} f_t(s) T(s, a_t, s') Z(o, s', a_t)."""
        return jnp.exp(self.log_observation_probability(model, f, action, z))

    def binned_observation_probability(self, model: PoseModel, f: jax.Array, action: jax.Array, bins: jax.Array,
                                       edges: jax.Array) -> jax.Array:
        """Eq. 4.22 for a discretized observation: ``bins`` [n_rays] int, reading i in
        [edges[b], edges[b+1]) (``ReadingModel.bin_probs``); sums to 1 over all bin vectors
        (``sensor_model="rays"`` only)."""
        probs = self.readings.bin_probs(model.expected, edges)  # [n, H, W, z³, R, B]
        idx = jnp.asarray(bins).reshape((1,) * 4 + (-1, 1))
        z = jnp.mean(jnp.prod(jnp.take_along_axis(probs, idx, axis=-1)[..., 0], axis=-1), axis=-1)
        return jnp.sum(self.predict(model, f, action) * z * model.free[None])

    # -- estimates ---------------------------------------------------------------------------
    def mode(self, f: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The most likely state's representative pose: (pos [2], theta)."""
        n, h, w = f.shape
        k, r, c = jnp.unravel_index(jnp.argmax(f), (n, h, w))
        res = self.cell
        return jnp.stack([(c + 0.5) * res, (r + 0.5) * res]).astype(jnp.float32), self.headings[k]

    def mean_position(self, f: jax.Array) -> jax.Array:
        """E[position] under f (m)."""
        x, y = self.centres(f.shape[1:])
        p = jnp.sum(f, axis=0)
        return jnp.stack([jnp.sum(p * x), jnp.sum(p * y)])

    def spread(self, f: jax.Array) -> jax.Array:
        """sqrt(E |position - E position|²) under f (m): how far from localized the belief is."""
        x, y = self.centres(f.shape[1:])
        p = jnp.sum(f, axis=0)
        mx, my = jnp.sum(p * x), jnp.sum(p * y)
        return jnp.sqrt(jnp.maximum(jnp.sum(p * ((x - mx) ** 2 + (y - my) ** 2)), 0.0))

    # -- particles (Monte Carlo localization) ------------------------------------------------
    def sample_particles(self, key: jax.Array, f: jax.Array, n: int) -> Particles:
        """``n`` particles drawn from a histogram belief: a state by its probability, then a pose
        uniform in its cell and heading bin (the histogram's own reading of a state)."""
        k_s, k_x, k_t = jax.random.split(key, 3)
        nh, h, w = f.shape
        cdf = jnp.cumsum(jnp.maximum(f.reshape(-1), 0.0))  # inverse-CDF draws: O(n log S), no [n, S] Gumbels
        u = jax.random.uniform(k_s, (n,)) * cdf[-1]
        idx = jnp.minimum(jnp.searchsorted(cdf, u, side="right"), cdf.shape[0] - 1)
        k, r, c = jnp.unravel_index(idx, (nh, h, w))
        res = self.cell
        u = jax.random.uniform(k_x, (n, 2))
        pos = jnp.stack([(c + u[:, 0]) * res, (r + u[:, 1]) * res], -1).astype(jnp.float32)
        theta = (k.astype(jnp.float32) + jax.random.uniform(k_t, (n,)) - 0.5) * jnp.float32(self.bin_width)
        return Particles(pos=pos, theta=world.wrap_angle(theta), weight=jnp.full((n,), 1.0 / n, jnp.float32))

    def uniform_poses(self, key: jax.Array, free: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
        """``n`` poses uniform over S: a free state cell (``free`` [H, W]), a position uniform in it and
        a heading uniform on the circle (the distribution of ``sample_particles`` of
        ``uniform_prior``, without building the [n_headings, H, W] histogram)."""
        h, w = free.shape
        k_c, k_x, k_t = jax.random.split(key, 3)
        # Inverse-CDF draws over the free cells (integer counts: exact; O(n log HW) work and memory,
        # where ``jax.random.categorical(shape=(n,))`` would draw n × H·W Gumbels: 7 GB at 16k
        # particles on a 120 × 120 map).
        cnt = jnp.cumsum(free.reshape(-1).astype(jnp.int32))
        u = jnp.floor(jax.random.uniform(k_c, (n,)) * cnt[-1]).astype(jnp.int32)
        idx = jnp.minimum(jnp.searchsorted(cnt, jnp.minimum(u, cnt[-1] - 1), side="right"), h * w - 1)
        r, c = idx // w, idx % w
        u = jax.random.uniform(k_x, (n, 2))
        pos = jnp.stack([(c + u[:, 0]) * self.cell, (r + u[:, 1]) * self.cell], -1).astype(jnp.float32)
        return pos, jax.random.uniform(k_t, (n,), minval=-jnp.pi, maxval=jnp.pi)

    def box_poses(self, key: jax.Array, free: jax.Array, lo: jax.Array, hi: jax.Array, theta: jax.Array,
                  theta_half: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
        """``n`` poses of a bounded prior: positions uniform over the free part of the axis-aligned box
        [lo, hi] (m, ``lo``/``hi`` [2] = (x, y)), headings uniform on [theta - theta_half, theta +
        theta_half] (wrapped). A state cell is drawn with probability ∝ its overlap area with the box
        (free cells only), then a point uniform in that overlap rectangle: exact, whatever the box's
        alignment to the cells. A box without free area falls back to all free cells (as
        ``uniform_poses``). O(n log HW), no [n, HW] draws."""
        h, w = free.shape
        res = self.cell
        k_c, k_x, k_t = jax.random.split(key, 3)
        lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
        x0 = jnp.arange(w, dtype=jnp.float32) * res
        y0 = jnp.arange(h, dtype=jnp.float32) * res
        ax0, ax1 = jnp.maximum(x0, lo[0]), jnp.minimum(x0 + res, hi[0])  # [W]: overlap in x
        ay0, ay1 = jnp.maximum(y0, lo[1]), jnp.minimum(y0 + res, hi[1])  # [H]
        area = jnp.maximum(ay1 - ay0, 0.0)[:, None] * jnp.maximum(ax1 - ax0, 0.0)[None, :] * free
        empty = jnp.sum(area) <= 0.0
        area = jnp.where(empty, free.astype(jnp.float32) * res * res, area)
        cdf = jnp.cumsum(area.reshape(-1))
        idx = jnp.searchsorted(cdf, jax.random.uniform(k_c, (n,)) * cdf[-1], side="right")
        idx = jnp.minimum(idx, h * w - 1)
        r, c = idx // w, idx % w
        bx0 = jnp.where(empty, x0[c], ax0[c])
        bx1 = jnp.where(empty, x0[c] + res, ax1[c])
        by0 = jnp.where(empty, y0[r], ay0[r])
        by1 = jnp.where(empty, y0[r] + res, ay1[r])
        u = jax.random.uniform(k_x, (n, 2))
        pos = jnp.stack([bx0 + u[:, 0] * (bx1 - bx0), by0 + u[:, 1] * (by1 - by0)], -1).astype(jnp.float32)
        th = theta + theta_half * jax.random.uniform(k_t, (n,), minval=-1.0, maxval=1.0)
        return pos, world.wrap_angle(th).astype(jnp.float32)

    def _cell_free(self, model: PoseModel, pos: jax.Array) -> jax.Array:
        res = self.cell
        h, w = model.free.shape
        c = jnp.floor(pos[..., 0] / res).astype(jnp.int32)
        r = jnp.floor(pos[..., 1] / res).astype(jnp.int32)
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        return inside & model.free[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)]

    def move_particles(self, key: jax.Array, model: PoseModel, p: Particles, action: jax.Array,
                       kidnap_redraw: bool = True) -> Particles:
        """Each particle moved by the env's motion model (``world.motion``, with its slip noise); a
        particle whose new cell is occupied or outside keeps its position (the blocked-move rule of T);
        with ``p_kidnap`` each is redrawn uniformly over S with that probability.

        The slip is drawn for all particles at once (two normals each, one threefry batch) rather than
        from a key per particle (``world.motion``'s own draw: a split and two draws per particle, 5x the
        cost of the move): ``world.motion`` runs noise-free from the heading plus the turn error, and the
        displacement is scaled by (1 + step error), the same Gaussian model as its noisy branch."""
        n = p.theta.shape[0]
        kidnap = self.cfg.p_kidnap > 0.0 and kidnap_redraw
        k_move, k_jump, k_new = jax.random.split(key, 3) if kidnap else (key, None, None)  # p_kidnap 0: the plain draws
        prm = self.params
        sig_h, sig_s = float(prm.heading_noise), float(prm.step_noise)
        quiet = prm.replace(heading_noise=0.0, step_noise=0.0)
        eps = jax.random.normal(k_move, (2, n)) if (sig_h > 0.0 or sig_s > 0.0) else jnp.zeros((2, n))
        pos, theta, _, _ = jax.vmap(world.motion, in_axes=(None, 0, 0, None, None))(
            k_move, p.pos, p.theta + sig_h * eps[0], action, quiet)
        pos = p.pos + (1.0 + sig_s * eps[1])[:, None] * (pos - p.pos)
        if prm.drive == "omni":  # the turn error tilts the step's direction, not the heading
            theta = p.theta
        ok = self._cell_free(model, pos)
        p = p.replace(pos=jnp.where(ok[:, None], pos, p.pos), theta=theta)
        if kidnap:  # the kidnap term of T: each particle to a uniform pose with that probability
            jump = jax.random.uniform(k_jump, (n,)) < self.cfg.p_kidnap
            pos_u, theta_u = self.uniform_poses(k_new, model.free, n)
            p = p.replace(pos=jnp.where(jump[:, None], pos_u, p.pos), theta=jnp.where(jump, theta_u, p.theta))
        return p

    def particle_log_likelihood(self, model: PoseModel, pos: jax.Array, theta: jax.Array, z: jax.Array) -> jax.Array:
        """log Z(o | pose) [P] of particles at continuous poses: exact rays from each pose, or the
        likelihood field (``sensor_model``)."""
        rm, p = self.readings, self.params
        if self.cfg.sensor_model == "rays":
            e = jax.vmap(lambda q, t: self.expected_readings(model.map, q, t))(pos, theta)  # [P, R]
            return jnp.sum(rm.log_likelihood(z[None, :], e), axis=-1)
        d = jax.vmap(lambda t: sensors.ray_directions(t, p.num_rays, p.ray_fov_deg))(theta)  # [P, R, 2]
        ends = pos[:, None, :] + (z + p.robot_radius)[None, :, None] * d
        ll = self.field_lookup(model.field_ll, ends)  # [P, R]: the precomputed log-likelihood field, interpolated
        at_r = 0.0
        if self.cfg.free_space_step > 0.0:
            at_r = self.free_space_log_likelihood(model, jnp.broadcast_to(pos[:, None, :], d.shape), d)  # [P, R]
        return jnp.sum(jnp.where(z[None, :] >= rm.max_range * (1.0 - _AT_END), at_r, ll), axis=-1)

    def reweight(self, model: PoseModel, p: Particles, z: jax.Array) -> Particles:
        """Weights ∝ weight × Z(o | pose), normalized (a particle's share of eq. 4.20's numerator);
        with ``min_ess`` > 0, weight × Z^β (``tempered_weights``)."""
        ll = self.particle_log_likelihood(model, p.pos, p.theta, z)
        if self.cfg.min_ess > 0.0:
            return p.replace(weight=tempered_weights(p.weight, ll, self.cfg.min_ess * p.weight.shape[0])[0])
        logw = jnp.log(jnp.maximum(p.weight, 0.0)) + ll
        w = jax.nn.softmax(jnp.where(jnp.isfinite(logw), logw, -jnp.inf))
        w = jnp.where(jnp.all(jnp.isfinite(w)), w, jnp.full_like(w, 1.0 / w.shape[0]))
        return p.replace(weight=w)

    def resample(self, key: jax.Array, p: Particles) -> Particles:
        """Systematic resampling when the effective sample size 1/Σw² is below
        ``resample_threshold`` × P (one uniform draw, P evenly spaced pointers into the CDF)."""
        n = p.weight.shape[0]
        idx = systematic_resample(key, p.weight)
        ess = 1.0 / jnp.sum(p.weight ** 2)
        do = ess < self.cfg.resample_threshold * n
        if self.cfg.resample_threshold >= 1.0:
            do = jnp.bool_(True)
        new = Particles(pos=p.pos[idx], theta=p.theta[idx], weight=jnp.full((n,), 1.0 / n, jnp.float32))
        return jax.tree.map(lambda a, b: jnp.where(do, a, b), new, p)

    def pf_correct(self, key: jax.Array, model: PoseModel, p: Particles, z: jax.Array) -> Particles:
        """Reweight by the readings, then resample (the first observation)."""
        return self.resample(key, self.reweight(model, p, z))

    def global_particles(self, key: jax.Array, model: PoseModel, z: jax.Array, n: int, pool: int = 1,
                         chunk: int = 65536) -> Particles:
        """``n`` particles of the uniform prior (eq. 4.19) corrected by the first readings ``z``: a pool
        of ``pool`` × n poses uniform over S (``uniform_poses``) weighted by Z(o | pose), then ``n``
        drawn from it by systematic resampling (equal weights). The same posterior as
        ``pf_correct`` of n uniform particles (``pool=1`` is exactly that, always resampled), sampled
        ``pool`` times more densely: global localization on a large map needs a particle near the
        true pose *and heading* at the start, and a 120 m map × 360° holds ~5 M poses of (0.5 m, 5°).
        The pool is scored ``chunk`` poses at a time (memory O(chunk), not O(pool × n))."""
        m = pool * n
        k_pose, k_res = jax.random.split(key)
        pos, theta = self.uniform_poses(k_pose, model.free, m)
        c = min(int(chunk), m)
        pad = (-m) % c
        pp = jnp.pad(pos, ((0, pad), (0, 0))).reshape(-1, c, 2)
        tt = jnp.pad(theta, (0, pad)).reshape(-1, c)
        ll = jax.lax.map(lambda a: self.particle_log_likelihood(model, a[0], a[1], z), (pp, tt)).reshape(-1)[:m]
        if self.cfg.min_ess > 0.0:  # tempered as ``reweight``: an ESS of min_ess × n among the pool
            w = tempered_weights(jnp.full((m,), 1.0 / m, jnp.float32), ll, self.cfg.min_ess * n)[0]
        else:
            w = jax.nn.softmax(ll)
            w = jnp.where(jnp.all(jnp.isfinite(w)), w, jnp.full_like(w, 1.0 / m))
        idx = systematic_resample(k_res, w, n)
        return Particles(pos=pos[idx], theta=theta[idx], weight=jnp.full((n,), 1.0 / n, jnp.float32))

    def pf_step(self, key: jax.Array, model: PoseModel, p: Particles, action: jax.Array, z: jax.Array,
                distrust=None, pool=None) -> Particles:
        """One step of Monte Carlo localization: move (T sampled), reweight (Z), resample; with
        ``inject_pool`` and ``p_kidnap`` > 0, the kidnap term driven by the readings
        (``pf_step_injected``; ``distrust``, ``pool``: see there)."""
        if self.cfg.inject_pool > 0 and self.cfg.p_kidnap > 0.0:
            return self.pf_step_injected(key, model, p, action, z, distrust, pool)
        k_move, k_res = jax.random.split(key)
        return self.resample(k_res, self.reweight(model, self.move_particles(k_move, model, p, action), z))

    def pf_step_injected(self, key: jax.Array, model: PoseModel, p: Particles, action: jax.Array,
                         z: jax.Array, distrust=None, pool=None) -> Particles:
        """A step of Monte Carlo localization whose kidnap term is carried by poses drawn by the
        readings (``LocalizationConfig.inject_pool``): weights (1 - p) w_i Z(x_i)^β for the moved
        particles and p mean_pool(Z^β) / K for each of K pool poses drawn ∝ Z^β (β = 1, or the
        ``min_ess`` tempering of the moved particles), then systematic resampling of the P + K to P.
        p: the config's ``p_kidnap``, or ``p_kidnap_localized`` once the belief is localized, unless
        ``distrust`` (a bool scalar, traced or not) is true: then ``p_kidnap`` (an acting rule that has
        found the estimate wrong, ``planners.localized``). ``pool``: (pos [M, 2], theta [M]), the
        candidate poses, instead of ``inject_pool`` poses uniform over S (``planners.localized``'s
        histogram proposal draws them from a predicted histogram belief: the pool then follows the
        whole history of readings, not this step's alone)."""
        cfg = self.cfg
        n = p.weight.shape[0]
        m = int(cfg.inject_pool) if pool is None else int(pool[1].shape[0])
        k_inj = int(cfg.inject_count) or max(1, m // 8)
        k_move, k_pool, k_sel, k_res = jax.random.split(key, 4)
        moved = self.move_particles(k_move, model, p, action, kidnap_redraw=False)
        ll = self.particle_log_likelihood(model, moved.pos, moved.theta, z)
        ll = jnp.where(jnp.isfinite(ll), ll, -1e30)
        beta = tempered_weights(moved.weight, ll, cfg.min_ess * n)[1] if cfg.min_ess > 0.0 else 1.0
        pool_pos, pool_th = self.uniform_poses(k_pool, model.free, m) if pool is None else pool
        llp = self.particle_log_likelihood(model, pool_pos, pool_th, z)
        p_kid = cfg.p_kidnap
        if cfg.p_kidnap_localized is not None:
            p_kid = jnp.where(particle_localized(p, model.free.shape, self.cell, cfg.localized_radius,
                                                 cfg.localized_mass), cfg.p_kidnap_localized, cfg.p_kidnap)
            if distrust is not None:
                p_kid = jnp.where(distrust, cfg.p_kidnap, p_kid)
        w, pool_w = injection_weights(moved.weight, ll, llp, p_kid, k_inj, beta)
        sel = systematic_resample(k_sel, pool_w, k_inj)
        idx = systematic_resample(k_res, w, n)
        pos = jnp.concatenate([moved.pos, pool_pos[sel]])[idx]
        theta = jnp.concatenate([moved.theta, pool_th[sel]])[idx]
        return Particles(pos=pos, theta=theta, weight=jnp.full((n,), 1.0 / n, jnp.float32))

    def bin_particles(self, p: Particles, shape) -> jax.Array:
        """The particle belief as a histogram over S: [n_headings, H, W] (what TV distances compare)."""
        k, r, c = jax.vmap(self.state_of)(p.pos, p.theta)
        h, w = shape
        r, c = jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)
        return jnp.zeros((self.n_headings, h, w), jnp.float32).at[k, r, c].add(p.weight)

    @staticmethod
    def particle_mean(p: Particles) -> tuple[jax.Array, jax.Array]:
        """Weighted mean position [2] and circular-mean heading of the particles."""
        pos = jnp.sum(p.weight[:, None] * p.pos, axis=0)
        theta = jnp.arctan2(jnp.sum(p.weight * jnp.sin(p.theta)), jnp.sum(p.weight * jnp.cos(p.theta)))
        return pos, theta


def tempered_weights(weight: jax.Array, ll: jax.Array, ess_min, iters: int = 12) -> tuple[jax.Array, jax.Array]:
    """(w ∝ weight × exp(β ll) normalized, β): the largest β in [2^-iters, 1] (bisection on log2 β,
    ``iters`` halvings of [-iters, 0]) whose weights have an effective sample size 1 / Σ w² ≥
    ``ess_min`` (β = 1 when the plain update keeps it; 2^-iters when none does). The ESS falls as
    β grows (the weights sharpen), so the bisection brackets the crossing."""
    logw0 = jnp.log(jnp.maximum(weight, 0.0))
    ll = jnp.where(jnp.isfinite(ll), ll, -1e30)

    def weights(beta):
        w = jax.nn.softmax(jnp.where(jnp.isfinite(logw0), logw0 + beta * ll, -jnp.inf))
        return jnp.where(jnp.all(jnp.isfinite(w)), w, jnp.full_like(w, 1.0 / w.shape[0]))

    ess = lambda beta: 1.0 / jnp.sum(weights(beta) ** 2)

    def bisect(c, _):
        lo, hi = c  # log2 β: ess(2^lo) >= ess_min (or lo = -iters), ess(2^hi) < ess_min
        mid = 0.5 * (lo + hi)
        ok = ess(2.0 ** mid) >= ess_min
        return (jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)), None

    (lo, _), _ = jax.lax.scan(bisect, (jnp.float32(-iters), jnp.float32(0.0)), None, length=iters)
    beta = jnp.where(ess(1.0) >= ess_min, 1.0, 2.0 ** lo)
    return weights(beta), beta


def injection_weights(weight: jax.Array, ll: jax.Array, ll_pool: jax.Array, p_kidnap: float, k: int,
                      beta=1.0) -> tuple[jax.Array, jax.Array]:
    """The weights of ``Localizer.pf_step_injected``: (w [P + k], normalized: the P moved particles
    ∝ (1 - p) weight_i Z_i^β, then k injected poses of ∝ p mean_pool(Z^β) / k each; pool_w [M]: the
    pool's draw probabilities ∝ Z^β). ``ll`` [P], ``ll_pool`` [M]: log Z of the particles and of the
    pool."""
    ll = beta * jnp.where(jnp.isfinite(ll), ll, -1e30)
    llp = beta * jnp.where(jnp.isfinite(ll_pool), ll_pool, -1e30)
    m = ll_pool.shape[0]
    inj = jnp.log(p_kidnap) + jax.nn.logsumexp(llp) - math.log(m) - math.log(k)
    logw = jnp.concatenate([jnp.log1p(-jnp.asarray(p_kidnap, jnp.float32)) + jnp.log(jnp.maximum(weight, 1e-38)) + ll,
                            jnp.full((k,), inj)])
    w = jax.nn.softmax(logw)
    w = jnp.where(jnp.all(jnp.isfinite(w)), w, jnp.full_like(w, 1.0 / w.shape[0]))
    return w, jax.nn.softmax(llp)


def particle_spread(p: Particles) -> jax.Array:
    """sqrt(E |position - E position|²) under the particle weights (m): ``Localizer.spread`` of the
    particle belief (the explore-until-localized rule's test)."""
    mean = jnp.sum(p.weight[:, None] * p.pos, axis=0)
    return jnp.sqrt(jnp.maximum(jnp.sum(p.weight * jnp.sum((p.pos - mean) ** 2, axis=-1)), 0.0))


def particle_estimate(p: Particles, shape, cell: float, radius: float = 1.5) -> tuple[jax.Array, jax.Array]:
    """The pose estimate of a particle belief on a map of ``shape`` (H, W) cells of ``cell`` m: the
    weighted mean position and circular-mean heading of the particles within ``radius`` m of the
    centre of the densest cell, where a cell's density is the weight in it and its 8 neighbours (a 3 ×
    3-cell window: the mode of a multimodal belief, not the mean between its modes). O(P + HW), so it
    scales to 64k particles on 250 × 250 maps where ``LocalizedEnv``'s P × P neighbour count does
    not. (Particles outside the map are clamped to its border cells for the density only.)"""
    h, w = shape
    r = jnp.clip(jnp.floor(p.pos[:, 1] / cell).astype(jnp.int32), 0, h - 1)
    c = jnp.clip(jnp.floor(p.pos[:, 0] / cell).astype(jnp.int32), 0, w - 1)
    hist = jnp.zeros((h, w), jnp.float32).at[r, c].add(p.weight)
    win = jax.lax.reduce_window(jnp.pad(hist, 1), 0.0, jax.lax.add, (3, 3), (1, 1), "VALID")  # [H, W]
    best = jnp.argmax(win)
    centre = jnp.stack([(best % w + 0.5) * cell, (best // w + 0.5) * cell]).astype(jnp.float32)
    near = jnp.sum((p.pos - centre) ** 2, axis=-1) <= radius * radius
    wt = jnp.where(near, p.weight, 0.0)
    total = jnp.sum(wt)
    wt = jnp.where(total > 0, wt / jnp.where(total > 0, total, 1.0), p.weight)
    pos = jnp.sum(wt[:, None] * p.pos, axis=0)
    theta = jnp.arctan2(jnp.sum(wt * jnp.sin(p.theta)), jnp.sum(wt * jnp.cos(p.theta)))
    return pos, theta


def particle_localized(p: Particles, shape, cell: float, radius: float = 2.0, mass: float = 0.5) -> jax.Array:
    """Whether at least ``mass`` of the weight lies within ``radius`` m of ``particle_estimate`` (a
    test robust to a few far particles, where the spread is not)."""
    pos, _ = particle_estimate(p, shape, cell)
    near = jnp.sum((p.pos - pos) ** 2, axis=-1) <= radius * radius
    return jnp.sum(jnp.where(near, p.weight, 0.0)) >= mass


def systematic_resample(key: jax.Array, weight: jax.Array, n: int | None = None) -> jax.Array:
    """Indices [n] (default n = P) of a systematic resampling of normalized weights [P]: pointers
    (u + i) / n, u ~ U[0, 1), into the cumulative weights (one draw: low variance, O(n log P))."""
    n = weight.shape[0] if n is None else int(n)
    cdf = jnp.cumsum(weight)
    cdf = cdf / cdf[-1]
    u = (jax.random.uniform(key, ()) + jnp.arange(n, dtype=jnp.float32)) / n
    return jnp.minimum(jnp.searchsorted(cdf, u, side="right"), weight.shape[0] - 1).astype(jnp.int32)


def total_variation(f: jax.Array, g: jax.Array) -> jax.Array:
    """½ Σ |f - g| of two beliefs on the same states."""
    return 0.5 * jnp.sum(jnp.abs(f - g))


def expected_value(f: jax.Array, r: jax.Array) -> jax.Array:
    """Eq. 4.23 / 4.25: r(f, a) = Σ_s f(s) R(s, a) for a table ``r`` [..., n_headings, H, W] (any
    leading action axes) and a belief ``f`` [n_headings, H, W]."""
    return jnp.sum(r * f, axis=(-3, -2, -1))


# ---------------------------------------------------------------------------------------------
# Acting on the belief: any reactive learner with its pose replaced by the filter's estimate
# ---------------------------------------------------------------------------------------------
@struct.dataclass
class PoseBeliefState(EnvStateView):
    """The env state plus the robot's particle belief of its own pose and that belief's estimate
    (the env state's fields read through: ``types.EnvStateView``)."""

    env: Any
    parts: Particles
    est_pos: jax.Array  # float32 [2]: the estimate the observation's V/I and the safe-state rule use
    est_theta: jax.Array  # float32 []
    kid_pos: jax.Array  # float32 [2]: where a kidnapping carries the robot (drawn at the episode's start)
    kid_theta: jax.Array  # float32 []


class LocalizedEnv(EnvWrapper):
    """A ``NavEnv`` whose policy knows its pose only through Monte Carlo localization (issue 17 (c);
    thesis §4.2.2, §4.4.2): the map is known, the pose is not.

    Every step the particle filter (``Localizer.pf_step``: the env's motion model, exact rays, the
    executed action and this step's readings) updates the robot's belief; the observation keeps the
    true readings D_t and wall flags (what the sensors give) and takes V_t and I_t from the
    estimate (the goal's sector from the estimated pose and heading, the goal's line of sight on
    the known map from the estimated position); the safe-state rule aims from the estimate too (SS
    itself, nothing within R, is a reading). Rewards, termination and statistics are the true
    ones'. ``prior``: "uniform" (an unknown start: particles uniform over the free cells and
    headings) or "known" (all at the true start pose). ``kidnap_at``: at that step of an episode
    the robot is carried to a random free pose (clearance >= 0.5 m, heading uniform), which the
    filter is not told (``LocalizationConfig.p_kidnap`` lets it recover). The estimate: the
    weighted mean of the particles within 1 m of the densest one (a mean of all would sit between
    the modes of a spread belief). Only the exact-ray sensor model (the likelihood field would have
    to ride in the state) and the 20-value reactive observation (eq. 5.13) are supported.
    """

    reports_est_error = True  # info["est_error"]: evaluation.rollout keeps it over the episode

    def __init__(self, env, params: EnvParams, cfg: LocalizationConfig | None = None, particles: int = 256,
                 prior: str = "uniform", kidnap_at: int | None = None):
        cfg = (cfg or LocalizationConfig(n_headings=36, sensor_model="rays")).validate()
        fail_unless(cfg.sensor_model == "rays", f"LocalizedEnv: sensor_model={cfg.sensor_model!r}: allowed values are 'rays'")
        fail_unless(prior in ("uniform", "known"), f"prior={prior!r}: allowed values are 'uniform', 'known'")
        fail_unless(isinstance(particles, int) and particles >= 2, f"particles={particles!r}: allowed values are integers >= 2")
        fail_unless(kidnap_at is None or (isinstance(kidnap_at, int) and 0 <= kidnap_at < params.max_steps),
                    f"kidnap_at={kidnap_at!r}: allowed values are None or 0 .. max_steps - 1 = {params.max_steps - 1}")
        from jaxnav.env import obs_size

        fail_unless(obs_size(params) == 20 and params.num_rays == 9,
                    "LocalizedEnv: the env's observation must be eq. 5.13's 20 values (9 rays, reactive)")
        self.env, self.loc, self.n_particles, self.prior, self.kidnap_at = env, Localizer(params, cfg), particles, prior, kidnap_at

    def _model(self, m: Map) -> PoseModel:
        """The particle filter's view of map ``m`` (no histogram tables, no likelihood field)."""
        e = jnp.zeros((0,), jnp.float32)
        return PoseModel(map=m, free=self.loc.free_cells(m), free_to=e, expected=e, field=e, field_ll=e)

    def _estimate(self, p: Particles) -> tuple[jax.Array, jax.Array]:
        near = jnp.linalg.norm(p.pos[:, None, :] - p.pos[None, :, :], axis=-1) < 1.0  # [P, P]
        best = jnp.argmax(near.astype(jnp.float32) @ p.weight)
        w = p.weight * near[best]
        w = w / jnp.maximum(jnp.sum(w), 1e-12)
        pos = jnp.sum(w[:, None] * p.pos, axis=0)
        return pos, jnp.arctan2(jnp.sum(w * jnp.sin(p.theta)), jnp.sum(w * jnp.cos(p.theta)))

    def _guess(self, obs: jax.Array, es, est_pos, est_theta, params: EnvParams) -> jax.Array:
        """``obs`` with V_t and I_t from the estimate (eq. 5.13's entries 9 and 10)."""
        from jaxnav.env import target_sector

        v = target_sector(est_pos, est_theta, es.target)
        delta = es.target - est_pos
        dist = jnp.linalg.norm(delta)
        t, _ = sensors.cast(est_pos, (delta / jnp.maximum(dist, 1e-9))[None, :], es.map, _no_discs(), params, 0,
                            reach=params.max_range + params.robot_radius)
        seen = (dist - params.robot_radius <= params.max_range) & (t[0] >= dist)
        return obs.at[9].set(v.astype(jnp.float32) / 8.0).at[10].set(seen.astype(jnp.float32))

    def _start(self, key: jax.Array, obs: jax.Array, es, params: EnvParams) -> PoseBeliefState:
        k_p, k_c, k_kid = jax.random.split(key, 3)
        n = self.n_particles
        if self.prior == "known":
            pos = jnp.broadcast_to(es.pos, (n, 2)).astype(jnp.float32)
            theta = jnp.broadcast_to(es.theta, (n,)).astype(jnp.float32)
        else:
            pos, theta = self.loc.uniform_poses(k_p, self.loc.free_cells(es.map), n)
        parts = Particles(pos=pos, theta=theta, weight=jnp.full((n,), 1.0 / n, jnp.float32))
        parts = self.loc.pf_correct(k_c, self._model(es.map), parts, obs[:9] * params.max_range)
        kp, kt = self.loc.uniform_poses(k_kid, self.loc.free_cells(es.map), 16)
        clear = jax.vmap(lambda q: world.clearance(q, es.map, _no_discs(), params))(kp)
        j = jnp.argmax(clear >= 0.5)
        est_pos, est_theta = self._estimate(parts)
        return PoseBeliefState(env=es, parts=parts, est_pos=est_pos, est_theta=est_theta, kid_pos=kp[j], kid_theta=kt[j])

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        params = self.default_params if params is None else params
        k_env, k_loc = jax.random.split(key)
        obs, es = self.env.reset(k_env, params)
        st = self._start(k_loc, obs, es, params)
        return self._guess(obs, es, st.est_pos, st.est_theta, params), st

    def reset_batch(self, key: jax.Array, n: int, params: EnvParams | None = None):
        """``n`` robots on new maps (the env's ``reset_batch``: a batch-drawing generator keeps its
        static split), each with a belief from the prior; what a learner's ``reset_envs`` calls."""
        params = self.default_params if params is None else params
        k_env, k_loc = jax.random.split(key)
        obs, es = self.env.reset_batch(k_env, n, params)
        st = jax.vmap(self._start, in_axes=(0, 0, 0, None))(jax.random.split(k_loc, n), obs, es, params)
        return jax.vmap(self._guess, in_axes=(0, 0, 0, 0, None))(obs, es, st.est_pos, st.est_theta, params), st

    def step(self, key: jax.Array, state: PoseBeliefState, action: jax.Array, params: EnvParams | None = None):
        """The env's step (the robot carried off first at ``kidnap_at``), then the filter's update
        from the executed action and the readings before any auto-reset; a new episode starts a
        new belief from the prior."""
        params = self.default_params if params is None else params
        k_env, k_pf, k_new = jax.random.split(key, 3)
        es = state.env
        if self.kidnap_at is not None:
            kid = es.time == self.kidnap_at
            es = es.replace(pos=jnp.where(kid, state.kid_pos, es.pos), theta=jnp.where(kid, state.kid_theta, es.theta))
        obs, es2, reward, term, trunc, info = self.env.step(k_env, es, action, params)
        z = info["final_observation"][:9] * params.max_range
        parts = self.loc.pf_step(k_pf, self._model(es.map), state.parts, action, z)
        est_pos, est_theta = self._estimate(parts)
        final = self._guess(info["final_observation"], es2, est_pos, est_theta, params)
        cont = PoseBeliefState(env=es2, parts=parts, est_pos=est_pos, est_theta=est_theta, kid_pos=state.kid_pos,
                               kid_theta=state.kid_theta)
        done = term | trunc
        new = jax.tree.map(lambda a, b: jnp.where(done, a, b), self._start(k_new, obs, es2, params), cont)
        info = dict(info, final_observation=final, est_error=jnp.linalg.norm(est_pos - info["final_pos"]))
        return self._guess(obs, es2, new.est_pos, new.est_theta, params), new, reward, term, trunc, info

    # -- the safe-state rule, aimed from the estimate ------------------------------------------------
    def safe_action(self, state: PoseBeliefState) -> jax.Array:
        return world.goal_seeking_action(state.est_pos, state.est_theta, state.env.target, self.default_params.drive)

    def is_safe(self, state: PoseBeliefState, params: EnvParams | None = None):
        return self.env.is_safe(state.env, params)

    def apply_safe_rule(self, state: PoseBeliefState, action, params=None, obs=None):
        return jnp.where(self.is_safe(state, params), self.safe_action(state), action)
