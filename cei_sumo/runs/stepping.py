"""The stepping loop of a traffic run (:mod:`.traffic`): SUMO stepped with the flow counters,
SUMO's collisions, departures and teleports counted every step, a progress bar, and SUMO's
errors during the run turned into one line.

**Progress.** When stderr is a terminal, a tqdm bar over the simulated time shows the CEI
vehicles driven, merged by the model and stalled (:meth:`~cei_sumo.control.plugin.CEIPlugin.counts`)
and the real-time factor, refreshed once per simulated second. Nothing is shown otherwise
(batches, tests, pipes).

**SUMO errors.** A route that does not fit its network, a vehicle SUMO cannot insert: SUMO
stops the simulation (libsumo raises ``FatalTraCIError``, traci loses its connection).
:func:`step` returns what it saw up to then, with the error as a :class:`SumoRunError`: one line
``<file>: vehicle <id>: <SUMO's message>`` (the file of the route or additional files that
defines the vehicle or its flow).
"""

from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .sumocfg import TrafficInputError


class SumoRunError(TrafficInputError):
    """SUMO stopped a traffic run: one line naming the file, the vehicle and SUMO's message
    (exit code 2 on the command line, like bad input)."""


def sumo_errors() -> tuple[type, ...]:
    """The exception types SUMO's two backends raise when the simulation fails."""
    out: list[type] = []
    try:
        import libsumo

        out += [libsumo.FatalTraCIError, libsumo.TraCIException]
    except ImportError:  # pragma: no cover
        pass
    import traci.exceptions as te

    out += [te.FatalTraCIError, te.TraCIException]
    return tuple(out)


_VEHICLE = re.compile(r"[Vv]ehicle '([^']*)'")


def _file_of(vehicle_id: str, files) -> Path | None:
    """The file (of ``files``) defining ``vehicle_id``, its flow (``<flow id>.<n>``) or its trip."""
    keys = [vehicle_id] + ([vehicle_id.rsplit(".", 1)[0]] if "." in vehicle_id else [])
    for key in keys:
        for f in files:
            try:
                text = Path(f).read_text(errors="replace")
            except OSError:
                continue
            if f'id="{key}"' in text or f"id='{key}'" in text:
                return Path(f)
    return None


def run_error(exc: BaseException, files, fallback: str | Path, error_log: Path | None = None) -> SumoRunError:
    """One line for SUMO's error: SUMO's message (the exception's, else the last ``Error:`` line
    of ``error_log``), the vehicle it names and the file that defines that vehicle (else
    ``fallback``, e.g. the ``.sumocfg``)."""
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if error_log is not None and error_log.is_file():
        lines = [ln[len("Error: "):] for ln in error_log.read_text(errors="replace").splitlines()
                 if ln.startswith("Error: ")]
        if lines and (not message or "connection closed" in message.lower()):
            message = lines[-1].strip()
    message = message.removeprefix("Error: ") or type(exc).__name__
    found = _VEHICLE.search(message)
    vid = found.group(1) if found else ""
    where = (_file_of(vid, files) if vid else None) or fallback
    return SumoRunError(f"{where}: vehicle {vid}: {message}" if vid else f"{where}: {message}")


@dataclass(frozen=True)
class Stepped:
    """What :func:`step` saw of SUMO over a run."""

    steps: int
    wall_s: float
    departed: int
    collision_pairs: dict
    """``(collider, victim) -> time (s)`` of SUMO's first report of each pair."""
    teleports: int
    cpu_s: float = math.nan
    """CPU time of the stepping loop (SUMO, the plugin as its step listener, the counters), s."""
    error: BaseException | None = None
    """SUMO's error that ended the run early (``None``: the run went to its end)."""
    end_time_s: float = math.nan
    """SUMO's time at the end of the loop, s."""

    def summary(self, counter, area_length_m: float, simulated_s: float, build_s: float) -> dict:
        """The summary entries of a traffic run about SUMO and speed (``counter``: the first area's)."""
        wall = self.wall_s
        return {
            "vehicles_inserted": int(self.departed),
            "vehicles_in_merge_area": len(counter.entered),
            "steps": self.steps,
            "wall_s": wall,
            "steps_per_s": self.steps / wall if wall > 0 else math.nan,
            "real_time_factor": simulated_s / wall if wall > 0 else math.nan,
            "planner_build_s": build_s,
            "sumo_collisions": len(self.collision_pairs),
            "sumo_collision_pairs": [f"{a}/{b}@{t}" for (a, b), t in self.collision_pairs.items()],
            "teleports": int(self.teleports),
            "merge_area_length_m": area_length_m,
            "cpu_s": self.cpu_s,
        }


class _Progress:
    """The tqdm bar over simulated time (module docstring); a no-op when stderr is no terminal."""

    def __init__(self, total_s: float | None, plugin, every_steps: int, enabled: bool | None = None):
        self.plugin, self.every = plugin, max(1, every_steps)
        self.bar = None
        if enabled is None:
            enabled = sys.stderr.isatty()
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total_s, unit="s", desc="simulated", file=sys.stderr, dynamic_ncols=True,
                            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s{postfix}" if total_s else None)
        self._shown_s = 0.0

    def update(self, steps: int, sim_s: float, wall_s: float) -> None:
        if self.bar is None or steps % self.every:
            return
        self.bar.update(sim_s - self._shown_s)
        self._shown_s = sim_s
        parts = []
        if self.plugin is not None:
            c = self.plugin.counts()
            parts.append(f"CEI driven {c['driven']}, merged {c['merged']}, stalled {c['stalled']}")
        if wall_s > 0:
            parts.append(f"{sim_s / wall_s:.2f}x real time")
        self.bar.set_postfix_str("; ".join(parts), refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def step(api, counters: list, more, *, step_s: float, total_s: float | None = None, plugin=None,
         progress: bool | None = None) -> Stepped:
    """Step SUMO while ``more(steps so far)``: flow counters updated, collisions and departures
    counted, every step (one loop for both kinds of traffic run). A SUMO error ends the loop;
    it is returned in :attr:`Stepped.error` (module docstring)."""
    pairs: dict = {}
    departed = steps = teleports = 0
    bar = _Progress(total_s, plugin, int(round(1.0 / step_s)), progress)
    t0, cpu0 = time.perf_counter(), time.process_time()
    error = None
    sim0 = math.nan
    try:
        sim0 = api.simulation.getTime()
        while more(steps):
            api.simulationStep()
            steps += 1
            t = api.simulation.getTime()
            for c in counters:
                c.update(api, t)
            for c in api.simulation.getCollisions():
                pairs.setdefault((c.collider, c.victim), round(t, 2))
            departed += api.simulation.getDepartedNumber()
            teleports += api.simulation.getStartingTeleportNumber()  # those starting in this step
            bar.update(steps, t - sim0, time.perf_counter() - t0)
    except sumo_errors() as exc:
        error = exc
    finally:
        bar.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    end = sim0 + steps * step_s if sim0 == sim0 else math.nan
    return Stepped(steps, wall, departed, pairs, teleports, cpu, error, end)
