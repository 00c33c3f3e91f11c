"""Each robot's battery: a 3.7 V LiPo drained by the servos, the LED and the MCU, charged from the light on its
solar panel (the projector's spots, ambient light, the charging zone: the authors' LED "oven"). Pure, vectorized
over the robots, stepped once per projector frame.

Energy: E += (eta * P_charge - P_load) dt, with P_charge the panel's power (its rating `panel_w` in full sun,
in proportion to the light on it, at most `panel_w`) while the charger runs (the battery is not full), and
P_load = mcu_w + 2 servo_idle_w + servo_w x (|left| + |right|) / 7 + led_w x (R + G + B) / (3 x 255).
The battery's voltage is its open-circuit voltage (the LiPo curve `battery_ocv`, state of charge -> V) plus
its internal resistance times the net current into it, so it sags while driving and rises under the oven.

The robot's status, as its firmware decides it (paper V.A): orange (charging) while the charger delivers at
least `charging_min_w` and the battery is under `battery_charged_v`; red (low battery) below `battery_low_v`,
until it is back over battery_low_v + battery_hysteresis_v; green otherwise. Empty (state of charge 0) the
robot browns out: no LED, no motion, no receiver, until the charge is back over `battery_restart_soc`.
"""
from __future__ import annotations

import numpy as np

KEYS = ("battery_capacity_mah", "battery_soc_initial", "battery_ocv", "battery_r_ohm", "battery_low_v",
        "battery_hysteresis_v", "battery_charged_v", "battery_restart_soc", "mcu_w", "servo_idle_w", "servo_w",
        "led_w", "panel_w", "projector_sun", "charger_efficiency", "charging_min_w")
NOMINAL_V = 3.7
IDLE, LOW, CHARGING, FLAT = "idle", "low_battery", "charging", "flat"


class Batteries:
    def __init__(self, a: dict, n: int, rng: np.random.Generator):
        missing = [k for k in KEYS if k not in a]
        if missing:
            raise KeyError(f"[arena] config lacks battery key(s): {', '.join(missing)}")
        self.n = n
        self.p = {k: a[k] for k in KEYS}
        cap = float(a["battery_capacity_mah"])
        if cap <= 0:
            raise ValueError(f"[arena] battery_capacity_mah = {cap}: must be > 0")
        self.capacity_j = cap * 1e-3 * 3600 * NOMINAL_V
        ocv = np.asarray(a["battery_ocv"], float)
        if ocv.ndim != 2 or ocv.shape[1] != 2 or ocv.shape[0] < 2 or np.any(np.diff(ocv[:, 0]) <= 0) \
                or ocv[0, 0] != 0 or ocv[-1, 0] != 1:
            raise ValueError("[arena] battery_ocv: pairs [state of charge, volts], the charge rising from 0 to 1")
        self.ocv_soc, self.ocv_v = ocv[:, 0], ocv[:, 1]
        lo_hi = a["battery_soc_initial"]
        lo, hi = (float(lo_hi), float(lo_hi)) if np.isscalar(lo_hi) else (float(lo_hi[0]), float(lo_hi[-1]))
        if not 0 <= lo <= hi <= 1:
            raise ValueError(f"[arena] battery_soc_initial = {lo_hi}: a charge 0..1, or [low, high] drawn uniform")
        self.soc = rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo)
        self.i_net = np.zeros(n)             # A into the battery (negative: out)
        self.charge_w = np.zeros(n)          # W the charger delivers into the battery
        self.load_w = np.zeros(n)
        self.flat = self.soc <= 0
        self.low = self.voltage() < float(a["battery_low_v"])

    def ocv(self, soc=None) -> np.ndarray:
        return np.interp(self.soc if soc is None else soc, self.ocv_soc, self.ocv_v)

    def voltage(self) -> np.ndarray:
        """Terminal voltage (V): what the robot's ADC reads."""
        return self.ocv() + self.i_net * float(self.p["battery_r_ohm"])

    def load(self, wheels: np.ndarray, led_rgb: list) -> np.ndarray:
        """Power (W) the robot draws with its wheel speeds (n, 2) and LED colours (RGB 0..255 or None)."""
        p = self.p
        led = np.array([0.0 if c is None else sum(c) / (3 * 255) for c in led_rgb]) if led_rgb else np.zeros(self.n)
        w = float(p["mcu_w"]) + 2 * float(p["servo_idle_w"]) + float(p["servo_w"]) * np.abs(wheels).sum(axis=1) / 7 \
            + float(p["led_w"]) * led
        return np.where(self.flat, 0.0, w)

    def panel_power(self, light: np.ndarray, oven_w: np.ndarray) -> np.ndarray:
        """The panel's power (W): `light` on it in units of the projector's full white, plus the oven's."""
        p = float(self.p["panel_w"])
        return np.minimum(p * float(self.p["projector_sun"]) * np.asarray(light, float) + oven_w, p)

    def step(self, dt_s: float, load_w: np.ndarray, panel_w: np.ndarray) -> None:
        full = self.soc >= 1.0
        self.charge_w = np.where(full, 0.0, float(self.p["charger_efficiency"]) * panel_w)
        self.load_w = load_w
        self.soc = np.clip(self.soc + (self.charge_w - load_w) * dt_s / self.capacity_j, 0.0, 1.0)
        self.i_net = (self.charge_w - load_w) / np.maximum(self.ocv(), 1.0)
        self.flat = np.where(self.flat, self.soc < float(self.p["battery_restart_soc"]), self.soc <= 0.0)
        v = self.voltage()
        lo = float(self.p["battery_low_v"])
        self.low = np.where(self.low, v < lo + float(self.p["battery_hysteresis_v"]), v < lo)

    def charging(self) -> np.ndarray:
        return (self.charge_w >= float(self.p["charging_min_w"])) & ~self.flat

    def status(self) -> list[str]:
        """Each robot's status as its firmware shows it: charging, low_battery, idle or flat (browned out)."""
        v = self.voltage()
        ready = v >= float(self.p["battery_charged_v"])
        ch = self.charging()
        return [FLAT if self.flat[i] else CHARGING if ch[i] and not ready[i] else LOW if self.low[i] else IDLE
                for i in range(self.n)]
