"""Nominal trajectories: straight line, 8-track, circle, rounded square, or a CSV reference.

A :class:`Reference` samples the nominal state ``x* = [x, y, theta, p_y]`` and force-form
input ``u*`` on the controller's time grid, long enough that every MPC horizon of the run
has samples (closed tracks continue onto the next lap, a line continues straight, a CSV
reference holds its last pose).

Built-in paths are followed by the slider's centre at constant speed ``v`` with the pusher
sticking at ``p_y = 0``. Such a push moves the slider along ``beta`` (its velocity
direction in the slider frame) with ``d beta / ds = kappa - (p_x / c^2) sin beta``; this
ODE is unstable forward in ``s`` (pushing is unstable), so it is integrated backward from
the steady turn at the path's end, which gives the bounded, dynamically consistent
nominal (the slider's heading is ``theta = psi - beta`` with ``psi`` the path tangent).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.errors import ConfigError, InputError

TRAJECTORIES = ("line", "eight", "circle", "square")

#: Geometry of the built-in tracks (m).
EIGHT_RADIUS_M = 0.15
CIRCLE_RADIUS_M = 0.15
SQUARE_SIDE_M = 0.3
SQUARE_CORNER_RADIUS_M = 0.1
LINE_DURATION_S = 6.0
#: The thesis's straight-line test starts 5 cm off the line, rotated by 30 degrees.
LINE_X0 = (0.0, 0.05, math.radians(30.0), 0.0)


@dataclass
class Reference:
    """A nominal trajectory sampled every ``dt``.

    Attributes:
        name: ``line``, ``eight``, ``circle``, ``square`` or ``csv``.
        dt: sample period (the controller period), s.
        t: sample times ``(K,)``, s.
        x: nominal states ``(K, 4)``.
        u: nominal force-form inputs ``(K, nu)``.
        v_ref_body: the reference's own velocity in its slider frame ``(K, 2)``.
        omega_ref: the reference's own turn rate ``(K,)``.
        dpy_ref: the reference's own pusher sliding speed ``(K,)``.
        n_run: number of controller steps of a run (its duration is ``n_run * dt``).
        x0: default initial state of a run.
        eval_t, eval_xy: times and positions where tracking errors are measured.
    """

    name: str
    dt: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    v_ref_body: np.ndarray
    omega_ref: np.ndarray
    dpy_ref: np.ndarray
    n_run: int
    x0: np.ndarray
    eval_t: np.ndarray
    eval_xy: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Run duration, s."""
        return self.n_run * self.dt

    def residual(self, model: PusherSliderModel) -> np.ndarray:
        """``f(x*, u*) - reference velocity`` in the nominal frame ``(K, 4)`` (0 if consistent)."""
        k = model.k
        fn = self.u[:, :k]
        ft = self.u[:, k : 2 * k]
        py = self.x[:, 3]
        vbx = model.l1 * fn.sum(axis=1)
        vby = model.l1 * ft.sum(axis=1)
        om = model.l3 * np.sum(-(py[:, None] + model.offsets[None]) * fn + model.px * ft, axis=1)
        return np.stack(
            [
                vbx - self.v_ref_body[:, 0],
                vby - self.v_ref_body[:, 1],
                om - self.omega_ref,
                self.u[:, -1] - self.dpy_ref,
            ],
            axis=1,
        )

    def position_at(self, t: np.ndarray) -> np.ndarray:
        """Nominal slider position at arbitrary times (linear interpolation) ``(n, 2)``."""
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.t, self.x[:, 0]), np.interp(t, self.t, self.x[:, 1])], 1)


# ----------------------------------------------------------------------------- paths
def _segments(name: str, laps: int, radius: float | None = None) -> list[tuple[float, float]]:
    """Path as (length, curvature) segments, starting at the origin heading +x."""
    if name == "line":
        return [(1.0, 0.0)]
    if name == "circle":
        r = radius or CIRCLE_RADIUS_M
        return [(2 * math.pi * r, 1.0 / r)] * laps
    if name == "eight":
        r = radius or EIGHT_RADIUS_M
        return [(2 * math.pi * r, 1.0 / r), (2 * math.pi * r, -1.0 / r)] * laps
    if name == "square":
        s, r = SQUARE_SIDE_M, SQUARE_CORNER_RADIUS_M
        straight = s - 2 * r
        lap = [(straight / 2, 0.0)]
        for i in range(4):
            lap.append((0.5 * math.pi * r, 1.0 / r))
            lap.append((straight if i < 3 else straight / 2, 0.0))
        return lap * laps
    raise ConfigError("trajectory", name, f"one of {TRAJECTORIES}")


def _lap_length(name: str, radius: float | None = None) -> float:
    return sum(length for length, _ in _segments(name, 1, radius))


def _sample_path(
    segments: list[tuple[float, float]], px: float, c: float, ds: float = 2.5e-4
) -> dict[str, np.ndarray]:
    total = sum(length for length, _ in segments)
    n = math.ceil(total / ds) + 1
    s = np.linspace(0.0, total, n)
    ds = s[1] - s[0]
    bounds = np.cumsum([0.0] + [length for length, _ in segments])
    kappa = np.zeros(n)
    for i, (_, k) in enumerate(segments):
        kappa[(s >= bounds[i] - 1e-12) & (s <= bounds[i + 1] + 1e-12)] = k
    # heading psi = int kappa ds (exact for piecewise-constant curvature, midpoint samples)
    km = 0.5 * (kappa[1:] + kappa[:-1])
    psi = np.concatenate([[0.0], np.cumsum(km * ds)])
    pm = 0.5 * (psi[1:] + psi[:-1])
    xs = np.concatenate([[0.0], np.cumsum(np.cos(pm) * ds)])
    ys = np.concatenate([[0.0], np.cumsum(np.sin(pm) * ds)])
    # beta: integrate d beta/ds = kappa - (px/c^2) sin(beta) backward from the steady turn
    a = px / c**2

    def steady(k: float) -> float:
        r = k / a
        return math.asin(r) if abs(r) < 1.0 else 0.0

    beta = np.zeros(n)
    beta[-1] = steady(float(kappa[-1]))
    for i in range(n - 1, 0, -1):
        k = 0.5 * (kappa[i] + kappa[i - 1])

        def fb(b: float, k: float = k) -> float:
            return k - a * math.sin(b)

        b = beta[i]
        h = -ds
        k1 = fb(b)
        k2 = fb(b + 0.5 * h * k1)
        k3 = fb(b + 0.5 * h * k2)
        k4 = fb(b + h * k3)
        beta[i - 1] = b + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    dbeta = kappa - a * np.sin(beta)
    return {"s": s, "x": xs, "y": ys, "psi": psi, "kappa": kappa, "beta": beta, "dbeta": dbeta}


def _validate_common(speed: float, dt: float, horizon: int) -> None:
    if not (isinstance(speed, int | float) and math.isfinite(speed) and 0 < speed <= 1.0):
        raise ConfigError("speed", speed, "a tracking speed in (0, 1] m/s")
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ConfigError("dt", dt, "a finite number > 0")
    if not (isinstance(horizon, int) and horizon >= 1):
        raise ConfigError("horizon", horizon, "an integer >= 1")


def _nominal_inputs(model: PusherSliderModel, vb: np.ndarray) -> np.ndarray:
    """Sticking nominal inputs at ``p_y = 0`` producing body velocity ``vb`` (n, 2)."""
    k = model.k
    u = np.zeros((vb.shape[0], model.nu))
    u[:, :k] = (vb[:, 0] / model.l1 / k)[:, None]
    u[:, k : 2 * k] = (vb[:, 1] / model.l1 / k)[:, None]
    return u


def make_reference(
    name: str,
    model: PusherSliderModel,
    *,
    speed: float = 0.05,
    dt: float = 0.03,
    horizon: int = 35,
    duration_s: float | None = None,
    radius_m: float | None = None,
) -> Reference:
    """Sample a built-in track (``line``, ``eight``, ``circle``, ``square``) for a run.

    The default duration is one lap (``LINE_DURATION_S`` for the line). ``radius_m``
    changes the radius of the circle or of the 8-track's loops (default 0.15 m).
    """
    if name not in TRAJECTORIES:
        raise ConfigError("trajectory", name, f"one of {TRAJECTORIES}")
    _validate_common(speed, dt, horizon)
    if radius_m is not None and not (math.isfinite(radius_m) and 0.02 <= radius_m <= 10.0):
        raise ConfigError("radius_m", radius_m, "a radius in [0.02, 10] m")
    if duration_s is None:
        duration_s = LINE_DURATION_S if name == "line" else _lap_length(name, radius_m) / speed
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError("duration_s", duration_s, "a finite number > 0")
    n_run = round(duration_s / dt)
    n_total = n_run + horizon + 2
    t = np.arange(n_total) * dt
    need = (t[-1] + dt) * speed
    if name == "line":
        segs = [(need + 0.05, 0.0)]
    else:
        laps = math.ceil(need / _lap_length(name, radius_m)) + 1
        segs = _segments(name, laps, radius_m)
    path = _sample_path(segs, model.px, model.c)
    s_t = speed * t
    x = np.interp(s_t, path["s"], path["x"])
    y = np.interp(s_t, path["s"], path["y"])
    psi = np.interp(s_t, path["s"], path["psi"])
    beta = np.interp(s_t, path["s"], path["beta"])
    dbeta = np.interp(s_t, path["s"], path["dbeta"])
    kappa = np.interp(s_t, path["s"], path["kappa"])
    theta = psi - beta
    vb = speed * np.stack([np.cos(beta), np.sin(beta)], axis=1)
    omega = speed * (kappa - dbeta)
    states = np.stack([x, y, theta, np.zeros_like(x)], axis=1)
    u = _nominal_inputs(model, vb)
    x0 = np.array(LINE_X0) if name == "line" else states[0].copy()
    ev = np.arange(n_run + 1)
    return Reference(
        name=name,
        dt=dt,
        t=t,
        x=states,
        u=u,
        v_ref_body=vb,
        omega_ref=omega,
        dpy_ref=np.zeros(n_total),
        n_run=n_run,
        x0=x0,
        eval_t=t[ev],
        eval_xy=states[ev, :2],
        meta={"speed_m_s": speed, "max_beta_rad": float(np.max(np.abs(beta)))},
    )


def read_reference_csv(path: str | Path) -> np.ndarray:
    """Read ``t_s,x_m,y_m,theta_rad`` rows (an optional header line) into an ``(n, 4)`` array."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: reference file not found")
    rows: list[list[float]] = []
    with path.open(newline="") as fh:
        for i, rec in enumerate(csv.reader(fh)):
            if not rec or all(not c.strip() for c in rec):
                continue
            if len(rec) < 4:
                raise InputError(f"{path}:{i + 1}: expected 4 columns t_s,x_m,y_m,theta_rad")
            try:
                vals = [float(c) for c in rec[:4]]
            except ValueError:
                if rows or i > 0:
                    raise InputError(f"{path}:{i + 1}: non-numeric value in {rec!r}") from None
                continue  # header line
            rows.append(vals)
    data = np.asarray(rows, dtype=float)
    if data.shape[0] < 2:
        raise InputError(f"{path}: a reference needs at least 2 samples, got {data.shape[0]}")
    if not np.all(np.isfinite(data)):
        raise InputError(f"{path}: non-finite values in the reference")
    if np.any(np.diff(data[:, 0]) <= 0):
        raise InputError(f"{path}: t_s must be strictly increasing")
    return data


def reference_from_samples(
    samples: np.ndarray, model: PusherSliderModel, *, dt: float = 0.03, horizon: int = 35
) -> Reference:
    """Build a :class:`Reference` from ``(n, 4)`` samples ``t_s, x_m, y_m, theta_rad``.

    The nominal input is the sticking push at ``p_y = 0`` closest (least squares) to the
    reference's body velocity and turn rate; an inconsistent reference leaves a residual
    the MPCs see as a known disturbance. After the last sample the pose is held.
    """
    samples = np.asarray(samples, dtype=float)
    _validate_common(1.0, dt, horizon)
    t0, t1 = float(samples[0, 0]), float(samples[-1, 0])
    n_run = max(1, math.floor((t1 - t0) / dt + 1e-9))
    n_total = n_run + horizon + 2
    t = t0 + np.arange(n_total) * dt
    th_s = np.unwrap(samples[:, 3])
    x = np.interp(t, samples[:, 0], samples[:, 1])
    y = np.interp(t, samples[:, 0], samples[:, 2])
    th = np.interp(t, samples[:, 0], th_s)
    vx = np.gradient(x, dt)
    vy = np.gradient(y, dt)
    om = np.gradient(th, dt)
    hold = t > t1
    vx[hold] = vy[hold] = om[hold] = 0.0
    c, s = np.cos(th), np.sin(th)
    vb = np.stack([c * vx + s * vy, -s * vx + c * vy], axis=1)
    # least-squares sticking input: f_n from v_x; f_t balancing v_y against omega
    l1, l3, px, cc = model.l1, model.l3, model.px, model.c
    fn = np.maximum(vb[:, 0] / l1, 0.0)
    ft = (l1 * vb[:, 1] + cc**2 * l3 * px * om) / (l1**2 + cc**2 * (l3 * px) ** 2)
    ft = np.clip(ft, -model.mu * fn, model.mu * fn)
    u = np.zeros((n_total, model.nu))
    u[:, : model.k] = (fn / model.k)[:, None]
    u[:, model.k : 2 * model.k] = (ft / model.k)[:, None]
    states = np.stack([x, y, th, np.zeros_like(x)], axis=1)
    inside = (samples[:, 0] >= t0) & (samples[:, 0] <= t0 + n_run * dt + 1e-9)
    return Reference(
        name="csv",
        dt=dt,
        t=t,
        x=states,
        u=u,
        v_ref_body=vb,
        omega_ref=om,
        dpy_ref=np.zeros(n_total),
        n_run=n_run,
        x0=states[0].copy(),
        eval_t=samples[inside, 0],
        eval_xy=samples[inside, 1:3],
        meta={"samples": int(samples.shape[0])},
    )


def write_reference_csv(path: str | Path, ref: Reference) -> None:
    """Write a reference's run window as ``t_s,x_m,y_m,theta_rad`` with a header line."""
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "x_m", "y_m", "theta_rad"])
        for i in range(ref.n_run + 1):
            w.writerow(
                [
                    f"{ref.t[i]:.6f}",
                    f"{ref.x[i, 0]:.8f}",
                    f"{ref.x[i, 1]:.8f}",
                    f"{ref.x[i, 2]:.8f}",
                ]
            )
