"""The live ground-station monitor: a rich Live dashboard, or plain lines when not a tty.

`snapshot(station, director)` turns the SwarmView and the pilot state into the pure
`monitor_view.MonitorSnapshot`; `Monitor` redraws it at 5 Hz on its own thread (ASCII boxes,
no alternate screen, so it works over SSH and in any terminal). When stdout is not a
terminal (a log file, CI), it prints one plain line every `plain_period_s` instead.
"""

from __future__ import annotations

import threading
import time

from rich.console import Console
from rich.live import Live

from formation.metrics import describe_error
from groundstation.monitor_view import AgentStatus, MonitorSnapshot, render_monitor
from groundstation.pilot import FlightDirector
from groundstation.process import GroundStation

STATUS_STALE_S = 1.0
"""A status older than this shows its mode with a '?' (the 5 Hz stream stopped)."""


def agent_rows(station: GroundStation, now: float) -> list[AgentStatus]:
    view = station.view
    rows = []
    for agent_id in sorted(set(view.alive) | set(view.statuses) | set(station.spec.ids)):
        st = view.statuses.get(agent_id)
        if st is None:
            rows.append(AgentStatus(agent_id, agent_id in view.alive))
            continue
        stale = now - st.stamp_s > STATUS_STALE_S
        ages: dict[int | str, float] = {k: v for k, v in st.data_ages_s.items()}
        rows.append(AgentStatus(
            agent_id, agent_id in view.alive, st.mode + ("?" if stale else ""), ages,
            None if st.bearing_error < 0 else st.bearing_error,
            st.solve_ms, st.deadline_misses, st.rejected_messages,
            battery_percent=None if st.battery_fraction < 0 else 100.0 * st.battery_fraction))
    return rows


def snapshot(station: GroundStation, director: FlightDirector | None = None,
             now: float | None = None) -> MonitorSnapshot:
    now = time.time() if now is None else now
    s = director.state if director else None
    pilot = director.pilot if director else None
    seq_t = director.sequence_time(now) if director else None
    return MonitorSnapshot(
        agents=agent_rows(station, now),
        bearing_error=station.view.error,
        formation_name=station.spec.name,
        formation_index=s.index if s else 0,
        formation_count=len(director.formations) if director else 1,
        motion=station.motion,
        joystick_connected=s.connected if s and pilot and pilot.reports_connection else None,
        input_source=pilot.kind if pilot else "none",
        hold=bool(s and (s.arena_hold or s.estopped)),
        time_s=seq_t,
        note=s.note if s else "",
        sim_alive=station.view.sim_alive,
        rejected=station.bus.rejects.total,
    )


def plain_line(snap: MonitorSnapshot, alive: list[int]) -> str:
    """One line for logs: time, members, formation, error, M_d, input, agent modes."""
    v = snap.motion.velocity_world
    modes = " ".join(f"{a.agent_id}:{a.mode}" for a in snap.agents)
    source = snap.input_source
    if snap.joystick_connected is not None:
        source += "" if snap.joystick_connected else " DISCONNECTED"
    t = "-" if snap.time_s is None else f"{snap.time_s:.1f}s"
    return (f"[gs] t={t} alive={alive} sim={'up' if snap.sim_alive else 'down'} "
            f"formation={snap.formation_name} ({snap.formation_index + 1}/"
            f"{snap.formation_count}) error={describe_error(snap.bearing_error)} "
            f"M_d=({v[0]:+.2f},{v[1]:+.2f},{v[2]:+.2f}) input={source} modes=[{modes}] "
            f"rejected={snap.rejected}" + (f" | {snap.note}" if snap.note else ""))


class Monitor:
    """Redraws the dashboard on a thread until `stop()`."""

    def __init__(self, station: GroundStation, director: FlightDirector | None = None, *,
                 rate_hz: float = 5.0, plain_period_s: float = 1.0,
                 console: Console | None = None, live: bool = True) -> None:
        self.station, self.director = station, director
        self.console = console or Console()
        self.live = live and self.console.is_terminal
        self.period = 1.0 / rate_hz if self.live else plain_period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="monitor", daemon=True)

    def start(self) -> Monitor:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def _snapshot(self) -> MonitorSnapshot:
        return snapshot(self.station, self.director)

    def _run(self) -> None:
        if not self.live:
            while not self._stop.wait(self.period):
                self.console.print(plain_line(self._snapshot(), sorted(self.station.view.alive)),
                                   highlight=False, markup=False, soft_wrap=True)
            return
        with Live(render_monitor(self._snapshot()), console=self.console, auto_refresh=False,
                  transient=False, redirect_stdout=True, redirect_stderr=False) as live:
            while not self._stop.wait(self.period):
                live.update(render_monitor(self._snapshot()), refresh=True)
