"""``[sim] silent_vehicle``: a companion that dies mid-flight, and what its autopilot then flies.

From ``silent_from_s`` the companion sends nothing (no packets: :class:`~sitl_bridge.fleet.
hearing.CompanionViews` stops delivering them; no new setpoints). Its autopilot keeps flying the
last setpoint it received until COM_OF_LOSS_T (``[link] offboard_loss_timeout_s``, PX4's 1 s if
unset) has passed, then enters the fleet's offboard-loss failsafe (``[link]
offboard_loss_action``) through the emulated PX4's own navigator: Hold brakes to its stopping
point at MPC_ACC_HOR and keeps it, Land descends where it is, Return climbs and flies home. This
is the behaviour the safety filter's silent-vehicle ball assumes (docs/safety.md, section 5);
the position setpoints need the 6-DOF plant's cascade.
"""

from __future__ import annotations

import numpy as np

from companion.config import ConfigError, FleetConfig
from companion.settings import PX4_COM_OF_LOSS_T_S, AutopilotAction, parse_link_section
from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.navigator import Navigator
from sitl_bridge.autopilot.params import ParamStore, param_specs
from sitl_bridge.config import PlantKind, SimulationConfig
from sitl_bridge.world import airframe

FAILSAFES = {
    AutopilotAction.HOLD: NavState.HOLD,
    AutopilotAction.LAND: NavState.LAND,
    AutopilotAction.RETURN: NavState.RTL,
}
"""``offboard_loss_action`` -> the mode the emulated PX4 enters (Position needs RC: refused)."""


class DeadCompanion:
    """The silent vehicle's autopilot: the last setpoint, then the failsafe's."""

    def __init__(
        self,
        index: int,
        from_s: float,
        timeout_s: float,
        mode: NavState,
        nav: Navigator,
        home: np.ndarray,
    ) -> None:
        self.index = index
        self.home = np.asarray(home, dtype=float)
        """Where Return flies to: the vehicle's start."""
        self.from_s = from_s
        """Mission time the companion dies (its last setpoint is the tick before)."""
        self.timeout_s = timeout_s
        """COM_OF_LOSS_T: how long the autopilot flies the last setpoint."""
        self.mode = mode
        self.navigator = nav
        self._last: tuple[np.ndarray, float] | None = None
        self._last_t = 0.0
        self._failsafe = False

    def dead(self, t: float) -> bool:
        return t >= self.from_s

    def silence(self, t: float, broadcast: np.ndarray, command: np.ndarray) -> None:
        """A dead companion broadcasts nothing new: its row keeps the last command heard."""
        if self.dead(t):
            command[self.index] = broadcast[self.index]

    def fly(self, t: float, plant, dt: float) -> None:
        """Overwrite its setpoint row after the live vehicles' were written for this tick."""
        i, sp = self.index, plant.setpoint
        if not self.dead(t):
            self._last = (sp.acceleration[i].copy(), float(sp.yaw_rate[i]))
            self._last_t = t
            return
        if not self._failsafe and t - self._last_t <= self.timeout_s + 1e-9:
            acc, rate = self._last if self._last is not None else (np.zeros(3), 0.0)
            sp.acceleration[i], sp.yaw_rate[i] = acc, rate
            return
        if not self._failsafe:
            self._failsafe = True
            self.navigator.enter(
                self.mode, plant.position[i], plant.velocity[i], float(plant.yaw[i]), self.home
            )
        row = self.navigator.setpoint(np.array(plant.position[i]), dt)
        sp.position[i], sp.velocity[i], sp.acceleration[i] = row[0:3], row[3:6], row[6:9]
        sp.yaw[i], sp.yaw_rate[i] = row[9], row[10]


def dead_companion(
    config: FleetConfig, sim: SimulationConfig, plant: PlantKind
) -> DeadCompanion | None:
    """The ``[sim] silent_vehicle``'s failsafe, or None; a one-line ConfigError if it cannot fly."""
    vid = sim.sim.silent_vehicle
    if not vid:
        return None
    if plant is not PlantKind.SIX_DOF:
        raise ConfigError(
            "sim.silent_vehicle: the failsafe flies position setpoints, which need "
            f'plant = "six_dof" (got {plant.value!r})'
        )
    link = parse_link_section(config, read_key=False)
    mode = FAILSAFES.get(link.offboard_loss_action)
    if mode is None:
        raise ConfigError(
            f"sim.silent_vehicle: link.offboard_loss_action = "
            f"{link.offboard_loss_action.value!r} needs RC, which fleet sim does not model"
        )
    params = ParamStore(param_specs(airframe(sim)), sim.sitl.params)
    timeout = link.offboard_loss_timeout_s or PX4_COM_OF_LOSS_T_S
    index = config.ids.index(vid)
    home = config.vehicles[index].initial[:3]
    return DeadCompanion(index, sim.sim.silent_from_s, timeout, mode, Navigator(params), home)
