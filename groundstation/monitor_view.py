"""Pure rich renderables for the ground-station monitor (ASCII boxes: any terminal works)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from rich import box
from rich.console import Group, JustifyMethod
from rich.table import Table
from rich.text import Text

from formation.metrics import describe_error
from formation.trivial import TrivialMotion

STALE_LINK_S = 0.5
"""Link ages above this are shown as stale."""


@dataclass(frozen=True)
class AgentStatus:
    agent_id: int
    alive: bool
    mode: str = "?"
    link_ages_s: Mapping[int | str, float] = field(default_factory=dict)
    """Age (s) of the newest data of each stream: a neighbour id, or a stream name
    ("state", "bearings", "yaw/2", ...) as AgentStatus.data_ages_s gives them."""
    bearing_error: float | None = None
    """This agent's normalised bearing error over its own edges, in [0, 2]."""
    solve_ms: float | None = None
    deadline_misses: int = 0
    rejected_messages: int = 0
    battery_v: float | None = None
    battery_percent: float | None = None


@dataclass(frozen=True)
class MonitorSnapshot:
    agents: Sequence[AgentStatus]
    bearing_error: float | None = None
    """Swarm normalised bearing error ||e_beta|| / sqrt(|E|)."""
    formation_name: str = "-"
    formation_index: int = 0
    formation_count: int = 1
    motion: TrivialMotion = field(default_factory=TrivialMotion)
    joystick_connected: bool | None = None
    """None when no joystick is in use (keyboard or script input)."""
    input_source: str = "joystick"
    hold: bool = False
    time_s: float | None = None
    note: str = ""
    """One line of pilot-side state (emergency stop, arena hold, ignored commands)."""
    sim_alive: bool | None = None
    rejected: int = 0
    """Messages the ground station rejected."""


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, fmt)


def _stream_order(item: tuple[int | str, float]) -> tuple[int, int, str]:
    name = item[0]
    return (0, name, "") if isinstance(name, int) else (1, 0, str(name))


def _links(ages: Mapping[int | str, float]) -> Text:
    text = Text()
    for k, (neighbour, age) in enumerate(sorted(ages.items(), key=_stream_order)):
        if k:
            text.append(" ")
        style = "red" if not math.isfinite(age) or age > STALE_LINK_S else ""
        shown = "inf" if not math.isfinite(age) else f"{age:.2f}"
        text.append(f"{neighbour}:{shown}", style=style)
    return text if ages else Text("-")


def _battery(agent: AgentStatus) -> str:
    parts = []
    if agent.battery_v is not None:
        parts.append(f"{agent.battery_v:.1f}V")
    if agent.battery_percent is not None:
        parts.append(f"{agent.battery_percent:.0f}%")
    return " ".join(parts) or "-"


def _motion(m: TrivialMotion) -> str:
    vx, vy, vz = m.velocity_world
    return (f"v=({vx:+.2f},{vy:+.2f},{vz:+.2f}) m/s  yaw {math.degrees(m.yaw_rate_rad_s):+.1f}"
            f" deg/s  s' {m.scale_rate_m_s:+.2f} m/s")


def swarm_table(s: MonitorSnapshot) -> Table:
    table = Table(box=box.ASCII, show_header=False, title="swarm", title_justify="left")
    table.add_column("field", style="bold")
    table.add_column("value")
    table.add_row("bearing error", describe_error(s.bearing_error))
    table.add_row("formation", f"{s.formation_name} ({s.formation_index + 1}/{s.formation_count})"
                  + ("  HOLD" if s.hold else ""))
    table.add_row("M_d", _motion(s.motion))
    if s.joystick_connected is None:
        source = s.input_source
    else:
        source = f"{s.input_source} " + ("connected" if s.joystick_connected
                                         else "DISCONNECTED")
    table.add_row("input", Text(source, style="red" if s.joystick_connected is False else ""))
    if s.note:
        table.add_row("state", Text(s.note, style="bold red"))
    if s.sim_alive is not None:
        table.add_row("sim", "up" if s.sim_alive else Text("DOWN", style="red"))
    if s.rejected:
        table.add_row("gs rejected", str(s.rejected))
    if s.time_s is not None:
        table.add_row("time", f"{s.time_s:.1f} s")
    return table


def agents_table(agents: Sequence[AgentStatus]) -> Table:
    table = Table(box=box.ASCII, title="agents", title_justify="left")
    columns: tuple[tuple[str, JustifyMethod], ...] = (
        ("id", "right"), ("alive", "left"), ("mode", "left"), ("data ages [s]", "left"),
        ("err", "right"), ("solve ms", "right"), ("misses", "right"), ("rejected", "right"),
        ("battery", "right"))
    for name, justify in columns:
        table.add_column(name, justify=justify)
    for a in sorted(agents, key=lambda a: a.agent_id):
        table.add_row(
            str(a.agent_id),
            Text("yes" if a.alive else "NO", style="" if a.alive else "bold red"),
            a.mode, _links(a.link_ages_s), _num(a.bearing_error, ".3f"),
            _num(a.solve_ms, ".1f"), str(a.deadline_misses), str(a.rejected_messages),
            _battery(a))
    return table


def render_monitor(snapshot: MonitorSnapshot) -> Group:
    """The monitor screen: a swarm summary table above a per-agent table."""
    return Group(swarm_table(snapshot), agents_table(snapshot.agents))
