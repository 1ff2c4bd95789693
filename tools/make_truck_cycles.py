"""Generate the synthetic refuse-truck cycles shipped in ``hevoc/data/cycles/``.

The seed's refuse cycles (Serrao 2009, 4.6.1, Figs 4.15-4.19) are proprietary syntheses of
fleet measurements; these are synthetic cycles with the same character, generated
deterministically (a seeded random process) from the statistics below, and written with the
statistics they actually have to ``hevoc/data/cycles/REFUSE.md``:

- Approach: depot to route, ~20 min, highway near 60 mph with traffic slow-downs, empty truck.
- Route 1-3: stop-and-go collection, a stop every few tens of metres, 15 / 20 / 25 mph top
  speed, PTO hydraulic loads (lift arm, packer) of tens of kW at each stop, the payload growing
  at every stop; Route 1 residential (dense stops), Route 2 suburban, Route 3 commercial
  (dumpsters: fewer stops, longer and heavier lifts).
- Return: route to landfill and depot, highway near 55 mph, loaded.
- Shift: Approach + eight hours of routes (Route 1, 2, 3 in turn, the truck tipping its load
  between routes) + Return, ~31,000 s at 1 s.

The truck's acceleration is limited by the traction power of ``problems/refuse_truck.toml``
(so every cycle is drivable by it). Run ``python tools/make_truck_cycles.py`` to regenerate;
the output is byte-identical on every run.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pandas as pd

OUT = pathlib.Path(__file__).resolve().parents[1] / "hevoc" / "data" / "cycles"
MPH = 0.44704
G = 9.81

# the truck, as in problems/refuse_truck.toml (road load used only to limit the acceleration)
EMPTY_KG = 15000.0
DRAG_AREA_M2 = 6.0
ROLLING = 0.008
RHO = 1.2
WHEEL_POWER_W = 0.85 * 0.9 * 250e3  # 85 % of the motors' 250 kW electric limit, through eta = 0.9
BRAKE_MPS2 = 1.2

ROUTES = {
    # spacing_m: stop spacing (lognormal median, sigma); dwell_s: stop time; pto: kW and s per stop;
    # pickup_kg: refuse collected per stop; accel: m/s^2 target
    "route1": dict(top_mph=15, spacing_m=(35.0, 0.35), dwell_s=(10, 16), pto_kW=(22, 30), pto_s=(8, 12),
                   pickup_kg=(40, 80), accel=0.9, duration_s=1800, seed=11),
    "route2": dict(top_mph=20, spacing_m=(70.0, 0.40), dwell_s=(12, 20), pto_kW=(25, 35), pto_s=(10, 15),
                   pickup_kg=(60, 110), accel=0.8, duration_s=1800, seed=12),
    "route3": dict(top_mph=25, spacing_m=(160.0, 0.45), dwell_s=(30, 50), pto_kW=(35, 50), pto_s=(20, 30),
                   pickup_kg=(150, 300), accel=0.7, duration_s=1800, seed=13),
}
HIGHWAY = {
    "approach": dict(cruise_mph=60, duration_s=1200, mass_kg=EMPTY_KG, slowdowns=3, seed=21),
    "return": dict(cruise_mph=55, duration_s=1200, mass_kg=EMPTY_KG + 7000.0, slowdowns=3, seed=22),
}


def accessory_W(t: np.ndarray) -> np.ndarray:
    """Engine-driven accessories: 5 kW base (fan, steering, alternator) and the air compressor,
    2.5 kW for 30 s out of every 120 s."""
    return 5e3 + 2.5e3 * ((t % 120.0) < 30.0)


def max_accel(v: float, mass: float, target: float) -> float:
    """The target acceleration, limited by the traction power at speed ``v``."""
    road = 0.5 * RHO * DRAG_AREA_M2 * v**2 + ROLLING * mass * G
    if v < 0.5:
        return target
    return max(0.0, min(target, (WHEEL_POWER_W / v - road) / mass))


def route(name: str, spec: dict) -> pd.DataFrame:
    rng = np.random.default_rng(spec["seed"])
    vtop = spec["top_mph"] * MPH
    mass = EMPTY_KG
    v_list, pto_list, m_list = [0.0], [0.0], [mass]
    while len(v_list) < spec["duration_s"] + 1:
        # drive one stop spacing (trapezoidal profile at 1 s), then dwell with the PTO running
        median, sigma = spec["spacing_m"]
        dist = float(median * np.exp(sigma * rng.standard_normal()))
        top = vtop * float(rng.uniform(0.85, 1.0))
        x, v = 0.0, 0.0
        while True:
            brake_dist = v * v / (2 * BRAKE_MPS2)
            if x + v + brake_dist >= dist and v > 0:
                v_new = max(0.0, v - BRAKE_MPS2)
            else:
                v_new = min(top, v + max_accel(v, mass, spec["accel"]))
            x += 0.5 * (v + v_new)
            v = v_new
            v_list.append(v)
            pto_list.append(0.0)
            m_list.append(mass)
            if v == 0.0:
                break
        dwell = int(rng.integers(*spec["dwell_s"], endpoint=True))
        pto_s = min(dwell, int(rng.integers(*spec["pto_s"], endpoint=True)))
        pto_kW = float(rng.uniform(*spec["pto_kW"]))
        pickup = float(rng.uniform(*spec["pickup_kg"]))
        for j in range(dwell):
            v_list.append(0.0)
            pto_list.append(pto_kW * 1e3 if 1 <= j <= pto_s else 0.0)
            if j == 1:
                mass += pickup  # the bins are emptied into the body at the start of the lift
            m_list.append(mass)
    n = spec["duration_s"] + 1
    v = np.array(v_list[:n])
    v[-1] = 0.0
    if v[-2] > BRAKE_MPS2:  # end at rest without an impossible deceleration
        k = len(v) - 1
        while v[k - 1] - v[k] > BRAKE_MPS2:
            v[k - 1] = v[k] + BRAKE_MPS2
            k -= 1
    t = np.arange(n, dtype=float)
    return pd.DataFrame(dict(time_s=t, speed_mps=np.round(v, 4), P_pto_W=np.round(pto_list[:n], 1),
                             P_acc_W=accessory_W(t), mass_kg=np.round(m_list[:n], 1)))


def highway(name: str, spec: dict) -> pd.DataFrame:
    rng = np.random.default_rng(spec["seed"])
    n = spec["duration_s"] + 1
    mass = spec["mass_kg"]
    cruise = spec["cruise_mph"] * MPH
    t = np.arange(n, dtype=float)
    # target speed: urban start and end (30 mph for the first and last 150 s, with a stop at each
    # end), cruise with a smooth random fluctuation (sigma 1 m/s, 60 s correlation), and traffic
    # slow-downs to 30-40 mph
    noise = rng.standard_normal(n)
    kernel = np.exp(-0.5 * (np.arange(-180, 181) / 60.0) ** 2)
    smooth = np.convolve(noise, kernel / np.sqrt(np.sum(kernel**2)), mode="same")
    target = cruise + 1.0 * smooth
    urban = 30 * MPH
    target[t < 150] = urban
    target[t > n - 180] = urban
    for _ in range(spec["slowdowns"]):
        c = float(rng.uniform(250, n - 350))
        width = float(rng.uniform(40, 90))
        low = float(rng.uniform(30, 40)) * MPH
        dip = np.exp(-0.5 * ((t - c) / width) ** 2)
        target = target - (target - low) * dip * (t >= 150) * (t <= n - 180)
    stops = [float(rng.uniform(50, 100)), float(n - rng.uniform(60, 100))]
    v = np.zeros(n)
    for k in range(1, n):
        vk = v[k - 1]
        # a stop at a traffic light: brake to zero, wait 20 s
        stopping = any(s - 25 <= t[k] <= s for s in stops)
        want = 0.0 if stopping or t[k] >= n - 25 else target[k]
        if want > vk:
            v[k] = min(want, vk + max_accel(vk, mass, 0.6))
        else:
            v[k] = max(want, vk - BRAKE_MPS2)
    v[-1] = 0.0
    return pd.DataFrame(dict(time_s=t, speed_mps=np.round(v, 4), P_pto_W=np.zeros(n), P_acc_W=accessory_W(t),
                             mass_kg=np.full(n, mass)))


def shift(frames: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Approach, 16 routes (1, 2, 3 in turn: 8 h), Return, end to start."""
    order = ["approach"] + [f"route{1 + (i % 3)}" for i in range(16)] + ["return"]
    parts = [frames[order[0]]]
    for name in order[1:]:
        part = frames[name].iloc[1:].copy()
        part["time_s"] += parts[-1]["time_s"].iloc[-1]
        parts.append(part)
    out = pd.concat(parts, ignore_index=True)
    out["time_s"] = np.arange(len(out), dtype=float)
    return out


def statistics(name: str, df: pd.DataFrame) -> dict:
    v = df["speed_mps"].to_numpy()
    moving = v > 0.05
    starts = np.flatnonzero(np.diff(moving.astype(int)) == 1)
    dist = float(np.sum(0.5 * (v[1:] + v[:-1])))
    pto = df["P_pto_W"].to_numpy()
    return {
        "cycle": name,
        "duration_s": int(df["time_s"].iloc[-1]),
        "distance_km": round(dist / 1e3, 2),
        "top_speed_mph": round(float(v.max()) / MPH, 1),
        "mean_moving_speed_mph": round(float(v[moving].mean()) / MPH, 1),
        "stops": int(starts.size + (1 if moving[0] else 0)),
        "m_per_stop": round(dist / max(1, starts.size), 0),
        "PTO_kWh": round(float(pto.sum()) / 3.6e6, 2),
        "PTO_peak_kW": round(float(pto.max()) / 1e3, 1),
        "accessory_kWh": round(float(df["P_acc_W"].sum()) / 3.6e6, 2),
        "mass_start_kg": float(df["mass_kg"].iloc[0]),
        "mass_end_kg": float(df["mass_kg"].iloc[-1]),
    }


def markdown(table: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    for _, r in table.iterrows():
        lines.append("| " + " | ".join(str(x) for x in r.tolist()) + " |")
    return "\n".join(lines)


def main() -> None:
    frames = {name: route(name, spec) for name, spec in ROUTES.items()}
    frames.update({name: highway(name, spec) for name, spec in HIGHWAY.items()})
    frames["shift"] = shift(frames)
    rows = []
    for name in ("approach", "route1", "route2", "route3", "return", "shift"):
        df = frames[name]
        df.to_csv(OUT / f"refuse_{name}.csv", index=False, float_format="%.6g")
        rows.append(statistics(name, df))
    table = pd.DataFrame(rows)
    doc = (OUT / "REFUSE.md")
    doc.write_text(
        "# Synthetic refuse-truck cycles\n\n"
        "Generated by `python tools/make_truck_cycles.py` (deterministic; seeded random process). "
        "The seed's cycles (Serrao 2009, 4.6.1) are proprietary; these have their character: "
        "highway Approach (empty) and Return (loaded), stop-and-go Routes with a PTO hydraulic "
        "load at each stop and the payload growing stop by stop. Columns: `time_s, speed_mps, "
        "P_pto_W, P_acc_W, mass_kg` at 1 s. The generator's parameters (stop spacing, dwell, PTO "
        "power and duration, pickup mass, top speed) are in its `ROUTES` and `HIGHWAY` tables.\n\n"
        "Statistics of the shipped files:\n\n" + markdown(table) + "\n"
    )
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
