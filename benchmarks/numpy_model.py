"""The evjax vehicle model written again in plain NumPy, vectorised over a batch.

A baseline for benchmarks/bench_baselines.py: the same equations as
evjax (MODEL.md sections 3-6 with the 'lag' drive and the Dugoff tire; the
PI speed controller; RK4 with the exponential wheel update and the
wheel-body momentum correction of evjax/integrators.py and
evjax/vehicle.py), as a Python loop over time steps with NumPy arrays of
shape (B,) and (4, B). Pure-pursuit path following is left out (the
benchmark's random manoeuvres do not use it). tests/benchmarks/test_numpy_model.py
checks that it reproduces evjax, so the speed comparison is between equal
computations.
"""

from __future__ import annotations

import numpy as np


def _geometry(v):
    x = np.array([v["lf"], v["lf"], -v["lr"], -v["lr"]])[:, None]
    y = np.array([v["bf"] / 2, -v["bf"] / 2, v["br"] / 2, -v["br"] / 2])[:, None]
    return x, y


def params_from_evjax(params):
    """Plain float dictionaries from an evjax.Params (Dugoff tire)."""
    v = {k: float(getattr(params.vehicle, k)) for k in params.vehicle._fields}
    d = {k: float(getattr(params.drive, k)) for k in params.drive._fields}
    r = {k: float(getattr(params.driver, k)) for k in params.driver._fields}
    cx = np.asarray(params.tire.cx, np.float64)[[0, 0, 1, 1]][:, None]
    cy = np.asarray(params.tire.cy, np.float64)[[0, 0, 1, 1]][:, None]
    return dict(vehicle=v, drive=d, driver=r, cx=cx, cy=cy, eps_r=float(params.tire.eps_r))


def _dugoff(p, slip, tan_a, fz, mu, u):
    mu_eff = mu
    if p["eps_r"] != 0.0:
        mu_eff = mu * np.maximum(1 - p["eps_r"] * np.abs(u) * np.sqrt(slip**2 + tan_a**2 + 1e-24), 0)
    sx, sy = p["cx"] * slip, p["cy"] * tan_a
    d = np.sqrt(sx * sx + sy * sy + 1e-24)
    opl = np.where(slip >= -1, 1 + slip, 0.0)
    q = mu_eff * np.maximum(fz, 0) / (2 * d)
    adh = opl * q >= 1
    inv = 1 / np.where(adh, opl, 1.0)
    qs = np.where(adh, 0.0, q)
    sig = opl * qs
    gain = np.where(adh, inv, qs * (2 - sig))
    ds = np.maximum(d, 1e-3)
    dq = -qs * p["cx"] * sx / (ds * ds)
    dopl = np.where(slip >= -1, 1.0, 0.0)
    slope = np.where(
        adh, p["cx"] * inv * inv, p["cx"] * qs * (2 - sig) + sx * (dq * (2 - 2 * sig) - qs * qs * dopl)
    )
    return sx * gain, sy * gain, slope


def derivative(p, s, u, rate=False):
    """d state / dt; ``s`` and the result are dicts of arrays (B,) / (4, B)."""
    v, dr = p["vehicle"], p["drive"]
    x, y = _geometry(v)
    g, m, h = v["g"], v["m"], v["h"]
    wb = v["lf"] + v["lr"]
    front = np.clip((v["lr"] * g - h * s["ax_lt"]) / (wb * g), 0, 1) * m * g
    rear = m * g - front
    lf_ = np.clip(0.5 - h * s["ay_lt"] / (v["bf"] * g), 0, 1)
    lr_ = np.clip(0.5 - h * s["ay_lt"] / (v["br"] * g), 0, 1)
    fz = np.stack([front * lf_, front * (1 - lf_), rear * lr_, rear * (1 - lr_)])
    vxi = s["vx"] - y * s["r"]
    vyi = s["vy"] + x * s["r"]
    uu = vxi * u["cos"] + vyi * u["sin"]
    ww = -vxi * u["sin"] + vyi * u["cos"]
    ro = v["radius"] * s["omega"]
    den = np.maximum(np.maximum(np.abs(ro), np.abs(uu)), v["eps_v"])
    slip = (ro - uu) / den
    floor = np.maximum(np.abs(uu), v["eps_v"])
    tan_a = -ww / floor
    fx, fy, slope = _dugoff(p, slip, tan_a, fz, u["mu"], uu)
    dtorque = (u["torque_ref"] - s["torque"]) / dr["tau_m"]
    th = np.tanh(s["omega"] / 0.1)
    axle = s["torque"] - u["brake"] * th
    domega = (axle - v["radius"] * fx) / v["jw"]
    fxb = fx * u["cos"] - fy * u["sin"]
    fyb = fx * u["sin"] + fy * u["cos"]
    res = (
        0.5 * v["rho"] * v["area"] * v["cd"] * s["vx"] * np.abs(s["vx"])
        + m * g * np.sin(u["slope"])
        + v["crr"] * m * g * np.tanh(s["vx"] / 0.1)
    )
    ax = (fxb.sum(0) - res) / m
    ay = fyb.sum(0) / m
    dr_ = (x * fyb - y * fxb).sum(0) / v["jz"]
    c, sn = np.cos(s["psi"]), np.sin(s["psi"])
    d = dict(
        X=s["vx"] * c - s["vy"] * sn,
        Y=s["vx"] * sn + s["vy"] * c,
        psi=s["r"],
        vx=ax + s["r"] * s["vy"],
        vy=ay - s["r"] * s["vx"],
        r=dr_,
        omega=domega,
        torque=dtorque,
        ax_lt=(ax - s["ax_lt"]) / v["tau_lt"],
        ay_lt=(ay - s["ay_lt"]) / v["tau_lt"],
    )
    if not rate:
        return d
    wheel_max = np.abs(ro) >= floor
    dslip = (v["radius"] / den) * np.where(wheel_max, uu / np.where(wheel_max, ro, 1.0), 1.0)
    k = np.maximum((v["radius"] * slope * dslip + u["brake"] * (1 - th * th) / 0.1) / v["jw"], 0)
    return d, k


def _phi1(x):
    small = x < 0.1
    xs = np.where(small, 1.0, x)
    series = 1 - x / 2 + x**2 / 6 - x**3 / 24 + x**4 / 120 - x**5 / 720 + x**6 / 5040 - x**7 / 40320
    return np.where(small, series, -np.expm1(-xs) / xs)


def clamp_torque(dr, torque, omega):
    """The torque request clamped to the torque-speed envelope at wheel speed omega."""
    lim = np.minimum(dr["gear"] * dr["tm_max"], dr["p_max"] / np.maximum(np.abs(omega), 1e-3))
    w_top = dr["n_max"] / dr["gear"]
    faded = lim * np.clip((1.1 * w_top - np.abs(omega)) / (0.1 * w_top), 0.0, 1.0)
    fwd = omega >= 0.0
    return np.clip(torque, np.where(fwd, -lim, -faded), np.where(fwd, faded, lim))


#: The 'lag' drive's torque by its exact solution over the step, as evjax
#: integrates it; False: by the classical RK4 stages.
EXACT_LAG = True


def rk4_step(p, s, u, h):
    """One step of evjax's RK4 with the exponential wheel update and momentum correction.

    The 'lag' drive's request is clamped at the step start's wheel speeds
    and held over the step, as in evjax, and the torque follows its exact
    solution T(t) = T_ref + (T_n - T_ref) exp(-t / tau_m) over the step.
    """
    u = dict(u, torque_ref=clamp_torque(p["drive"], u["torque"], s["omega"]))
    lag = lambda t: u["torque_ref"] + (s["torque"] - u["torque_ref"]) * np.exp(-t / p["drive"]["tau_m"])  # noqa: E731
    add = lambda a, b, c: {k: a[k] + c * b[k] for k in a}  # noqa: E731
    f1, k = derivative(p, s, u, rate=True)
    w0 = s["omega"]
    x = k * h / 2
    phh = np.exp(-x)
    g_half = _phi1(x)
    g_full = g_half * (1 + phh) / 2
    ph = phh * phh
    c = k * w0 + f1["omega"]
    free = c * h * g_full
    y2 = add(s, f1, h / 2)
    y2["omega"] = phh * w0 + c * (h / 2) * g_half
    if EXACT_LAG:
        y2["torque"] = lag(h / 2)
    f2 = derivative(p, y2, u)
    n2 = f2["omega"] + k * y2["omega"] - c
    y3 = add(s, f2, h / 2)
    y3["omega"] = y2["omega"] + h / 2 * n2
    if EXACT_LAG:
        y3["torque"] = lag(h / 2)
    f3 = derivative(p, y3, u)
    n3 = f3["omega"] + k * y3["omega"] - c
    y4 = add(s, f3, h)
    y4["omega"] = ph * w0 + free + h * phh * n3
    if EXACT_LAG:
        y4["torque"] = lag(h)
    f4 = derivative(p, y4, u)
    n4 = f4["omega"] + k * y4["omega"] - c
    out = {key: s[key] + h * (f1[key] + 2 * f2[key] + 2 * f3[key] + f4[key]) / 6 for key in s}
    if EXACT_LAG:
        out["torque"] = lag(h)
    mean_domega = (f1["omega"] + 2 * f2["omega"] + 2 * f3["omega"] + f4["omega"]) / 6
    out["omega"] = ph * w0 + free + h / 6 * (2 * phh * n2 + 2 * phh * n3 + n4)
    v = p["vehicle"]
    x_w, y_w = _geometry(v)
    dfx = v["jw"] / v["radius"] * (mean_domega - (out["omega"] - w0) / h)
    dfxb, dfyb = dfx * u["cos"], dfx * u["sin"]
    dax, day = dfxb.sum(0) / v["m"], dfyb.sum(0) / v["m"]
    out["vx"] = out["vx"] + h * dax
    out["vy"] = out["vy"] + h * day
    out["r"] = out["r"] + h * (x_w * dfyb - y_w * dfxb).sum(0) / v["jz"]
    out["ax_lt"] = out["ax_lt"] + h * dax / v["tau_lt"]
    out["ay_lt"] = out["ay_lt"] + h * day / v["tau_lt"]
    return out


def simulate(p, m, *, record=False):
    """Roll out a batch of manoeuvres (numpy arrays with leading axis B).

    ``m`` holds steer (B, T), torque/brake/mu (B, T, 4), slope, v_ref,
    speed_control (B, T), v0 (B,), dt. Returns the final state (and, with
    ``record``, vx, yaw rate and wheel speeds at every step start).
    """
    v, drv = p["vehicle"], p["driver"]
    b, t_steps = m["steer"].shape
    z = np.zeros(b)
    s = dict(
        X=z.copy(),
        Y=z.copy(),
        psi=z.copy(),
        vx=m["v0"].astype(float),
        vy=z.copy(),
        r=z.copy(),
        omega=np.broadcast_to(m["v0"] / v["radius"], (4, b)).copy(),
        torque=np.zeros((4, b)),
        ax_lt=z.copy(),
        ay_lt=z.copy(),
    )
    speed_int = z.copy()
    m_eff = v["m"] + 4 * v["jw"] / v["radius"] ** 2
    rec = []
    for k in range(t_steps):
        err = m["v_ref"][:, k] - s["vx"]
        a_raw = drv["kp"] * err + drv["ki"] * speed_int
        a_cmd = np.clip(a_raw, drv["a_min"], drv["a_max"])
        wind = ((a_raw >= drv["a_max"]) & (err > 0)) | ((a_raw <= drv["a_min"]) & (err < 0))
        new_int = np.where(wind, speed_int, speed_int + err * m["dt"])
        sc = m["speed_control"][:, k]
        speed_int = np.where(sc > 0, new_int, speed_int)
        total = m_eff * v["radius"] * a_cmd
        steer = m["steer"][:, k]
        cs, sn = np.cos(steer), np.sin(steer)
        u = dict(
            cos=np.stack([cs, cs, np.ones(b), np.ones(b)]),
            sin=np.stack([sn, sn, z, z]),
            torque=m["torque"][:, k].T + sc * total / 4,
            brake=m["brake"][:, k].T,
            mu=m["mu"][:, k].T,
            slope=m["slope"][:, k],
        )
        if record:
            rec.append((s["vx"].copy(), s["r"].copy(), s["omega"].T.copy()))
        s = rk4_step(p, s, u, m["dt"])
    if record:
        return s, [np.stack(a, axis=1) for a in zip(*rec, strict=True)]
    return s


def maneuvers_to_numpy(ms):
    """An evjax batched Maneuver as the dict :func:`simulate` takes (float64)."""
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731
    if np.any(np.asarray(ms.path_follow) > 0):
        raise ValueError("maneuvers: the NumPy baseline has no pure-pursuit driver")
    return dict(
        steer=f(ms.steer),
        torque=f(ms.torque),
        brake=f(ms.brake),
        mu=f(ms.mu),
        slope=f(ms.slope),
        v_ref=f(ms.v_ref),
        speed_control=f(ms.speed_control),
        v0=f(ms.v0),
        dt=float(ms.dt),
    )
