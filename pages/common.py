"""What the pages share: the session's part, its settings, and core results cached by input.

Not a page itself (``app.py`` lists the pages). Each browser session keeps its own part,
settings and plan in ``st.session_state``; what the caches share between sessions is either
immutable (parts, world scenes) or finished (a converged plan cannot be stepped), so two
sessions never see each other's work.
"""

from __future__ import annotations

import collections
import hashlib
import os
import threading
import weakref

import numpy as np
import streamlit as st

from core.runtime import memory, plan_cache

from core import settings
from core.errors import InputError
from core.runtime.gate import Gate
from core.feedback.loop import FeedbackLoop
from core.model.part import load_isolated
from core.model.sensor import build_sensor
from core.planning.placement import auto_place
from core.robot import arm
from core.model.samples import load_sample, placed_in_cell
from core.settings import Settings

# the libraries and core, imported by now, live as long as the server: out of every later
# collection, so the full collection of each memory.trim walks only what sessions made
memory.freeze_imports()

DEFAULT_SAMPLE = "pillar"
APP_DEFAULTS = plan_cache.APP_DEFAULTS  # where the app starts: quick to plan
MAX_UPLOAD_MB = int(st.get_option("server.maxUploadSize"))  # .streamlit/config.toml
UPLOAD_TIMEOUT_S = 60.0  # an upload's parse and repair, in a child process
UPLOAD_MAX_TRIANGLES = 500_000  # a shared server plans no finer mesh (the command line: 1 M)


@st.cache_resource(show_spinner=False, max_entries=8)
def sample(name: str):
    """(Part, World) of a sample part, loaded once per server."""
    return load_sample(name)


@st.cache_resource(show_spinner=False, max_entries=4)
def upload(data: bytes, filename: str, units: str | None):
    """A Part from uploaded bytes, loaded and repaired once per distinct file and unit, in a
    child process with a time and triangle limit (:func:`core.model.part.load_isolated`)."""
    return load_isolated(data, name=filename.rsplit(".", 1)[0],
                         file_type=filename.rsplit(".", 1)[-1], units=units,
                         timeout_s=UPLOAD_TIMEOUT_S, max_triangles=UPLOAD_MAX_TRIANGLES)


def part_source():
    """(Part, World or None) as loaded, before the session's placement: the chosen sample, or
    the uploaded file, or the default sample."""
    source = st.session_state.get("source", ("sample", DEFAULT_SAMPLE))
    if source[0] == "sample":
        return sample(source[1])
    return upload(*source[1:]), None


def part_source_kind() -> str:
    """"sample" or "upload": where the session's part comes from."""
    return st.session_state.get("source", ("sample",))[0]


PART_KEYS = ("cell.pose", "cell.turn_deg", "cell.offset_mm")  # one part's place on the table


def current():
    """(Part, World or None, key): the session's part at its cell placement
    (:func:`core.model.samples.placed_in_cell` under the session's ``cell.*`` settings); ``key``
    names it for the caches, placement included."""
    part, world = part_source()
    try:
        part = placed_in_cell(part, world, Settings.of(values()))
    except InputError as exc:  # settings that came in past propose's checks
        st.error(f"{exc}. The part's default placement is used instead.")
        try:
            part = placed_in_cell(part, world, Settings.of(without_placement(values())))
        except InputError as again:
            st.error(str(again))
            st.stop()
    source = st.session_state.get("source", ("sample", DEFAULT_SAMPLE))
    return part, world, shared_key(part, source)


def without_placement(mapping: dict) -> dict:
    """``mapping`` without one part's place on the table (PART_KEYS), e.g. for a new part."""
    return {k: v for k, v in mapping.items() if k not in PART_KEYS}


def check_new_part(part, world) -> None:
    """Raise :class:`InputError` unless a newly chosen part fits the cell at its default
    place on the table (so the session never holds a part it cannot place)."""
    placed_in_cell(part, world, Settings.of(without_placement(values())))


def forget_placement() -> None:
    """Drop the old part's place on the table and its placement search; the Part page's
    placement widgets show the new part's."""
    st.session_state["values"] = without_placement(values())
    st.session_state["sync_cell_widgets"] = True
    st.session_state.pop("placement_search", None)


def cell_settings(part, mapping: dict | None = None):
    """The CellSettings that put ``part`` where it stands (its table, work point, turn and
    offset as ``part.cell`` records them, a sample's own defaults included), or None for a
    placement given as a matrix."""
    if part.cell is None:
        return None
    block = part.cell
    return settings.build("cell", {**(values() if mapping is None else mapping),
                                   "cell.table_z_mm": block["table_z_mm"],
                                   "cell.work_point_mm": tuple(block["work_point_mm"]),
                                   "cell.turn_deg": block["turn_deg"],
                                   "cell.offset_mm": tuple(block["offset_mm"])})


@st.cache_resource(show_spinner=False, max_entries=8)
def _placements(part_key, _part, search_key: tuple, _progress=None):
    return auto_place(_part, Settings.of(dict(search_key)), _progress)


def best_placements(part, key, progress=None):
    """:func:`core.planning.placement.auto_place` of the session's part in its cell, best first; run
    once per part and settings (the search takes 10-20 s)."""
    cell = cell_settings(part)
    search = without_placement(values())  # what the search chooses is not its input
    if cell is not None:
        search.update({"cell.table_z_mm": cell.table_z_mm,
                       "cell.work_point_mm": cell.work_point_mm})
    return _placements(key[:-1], part, frozen(search), progress)


def values() -> dict:
    """The session's settings by dotted name (the app's starting values for the rest)."""
    return st.session_state.setdefault("values", dict(APP_DEFAULTS))


def value(name: str):
    """One setting's current value in this session."""
    return values().get(name, settings.declarations()[name].default)


def propose(changes: dict, sections=None) -> bool:
    """Validate ``changes`` (dotted name -> value) with the rest of the session's settings and
    keep them if every section builds and the cell still works (the part placed on the table
    by ``cell.*``, the arm of ``robot.*`` loaded); otherwise show the error and keep the old
    values."""
    trial = {**values(), **changes}
    changed = {name.split(".")[0] for name, v in changes.items() if values().get(name) != v}
    try:
        for section in sections or settings.SECTIONS:
            settings.build(section, trial)
        if "cell" in changed:
            placed_in_cell(*part_source(), Settings.of(trial))
        if "robot" in changed:
            arm(settings.build("robot", trial))
    except InputError as exc:
        st.error(str(exc))
        return False
    st.session_state["values"] = trial
    return True


def number(name: str, label: str, container=st, **kwargs):
    """A number input for one setting, remembering its value across pages; the setting's
    meaning and dotted name are its help."""
    decl = settings.declarations()[name]
    current_value = value(name)
    return container.number_input(
        label, value=current_value, key=f"w:{name}",
        help=f"{decl.meaning} ({decl.unit or 'no unit'}); setting `{name}`", **kwargs)


def frozen(mapping: dict) -> tuple:
    """A hashable form of a settings dict, for cache keys."""
    return tuple(sorted(mapping.items()))


@st.cache_resource(show_spinner=False)
def planner_gate() -> Gate:
    """The server's one line for heavy work (f0, the loop's steps, Δ, the shared plans): as
    many at once as the machine has cores, the rest wait in turn
    (:class:`core.runtime.gate.Gate`)."""
    return Gate(os.cpu_count() or 1)


def gated(work):
    """``work()`` once the planner gate lets this session in; meanwhile its place in line.
    The memory the work freed is handed back to the system (:func:`core.runtime.memory.trim`)."""
    box = st.empty()

    def waiting(place, running):
        box.info(f"Waiting for the planner: **{place}** in line ({running} plan(s) running; "
                 f"{planner_gate().slots} run at once on this server).")

    with planner_gate().hold(waiting):
        box.empty()
        try:
            return work()
        finally:
            memory.trim()  # what the work freed goes back to the system, not to the heap


def server_status() -> str:
    """One line on the shared server: plans running and waiting, the server's memory."""
    import psutil

    gate = planner_gate()
    rss = psutil.Process().memory_info().rss / 2 ** 20
    return (f"Server: {gate.running} plan(s) running, {gate.waiting} waiting "
            f"({gate.slots} at once); memory {rss:,.0f} MB")


@st.cache_resource(show_spinner=False)
def _finished_keys() -> set:
    return set()  # the finished plans computed so far on this server


@st.cache_resource(show_spinner=False, max_entries=8)
def finished_plan(part_key, _part, _world, settings_key: tuple, seed: int) -> FeedbackLoop:
    """The whole plan (f0, then Γ, Λ, g_k to the switch K) for a part and settings, run once
    per server and slimmed, and kept on disk for the next server
    (:func:`core.runtime.plan_cache.finished`). It is finished, so sessions may share it: nothing
    can step it further."""
    loop = plan_cache.finished(_part, _world, Settings.of(dict(settings_key)), seed)
    _finished_keys().add((part_key, settings_key, seed))
    return loop


def shared_key(part, source) -> tuple:
    """The caches' name of a part from ``source`` (a session's ``source``) at its placement."""
    name = hashlib.sha1(source[1]).hexdigest() if source[0] == "upload" else source[1]
    return (source[0], name, source[-1] if source[0] == "upload" else None,
            tuple(np.round(part.placement, 9).ravel()))


def current_plan():
    """(loop, shared): the session's own plan, else the finished plan of the session's part
    and settings (computed once per server through the planner gate, or read from disk), so
    every page opened straight from its URL shows real results.

    The shared plan is of the session's seed if the server has it, else of seed 0: a new
    seed alone plans nothing (the student plans it with "Plan V0"), so a class typing their
    seeds does not queue twenty whole plans that nobody asked for."""
    own = st.session_state.get("loop")
    if own is not None:
        return own, False
    part, world, key = current()
    wanted = (key, plan_settings(), seed())
    if wanted not in _finished_keys():
        wanted = (key, plan_settings(), 0)
    if wanted in _finished_keys():
        return finished_plan(key, part, world, *wanted[1:]), True
    with st.spinner(f"Planning {part.name} to the switch K (once; shared by every page)..."):
        return gated(lambda: finished_plan(key, part, world, *wanted[1:])), True


def setup_loops(first) -> list:
    """The setups of the session's plan ``first``: itself, and the later setups the session
    planned after it (:func:`core.feedback.setups.second_setup`), while ``first`` is the plan
    shown."""
    kept = st.session_state.get("later_setups")
    return [first, *kept[1]] if kept is not None and kept[0] is first else [first]


def plan_key() -> tuple:
    """The name of the finished plan the session's current part, settings and seed make."""
    return current()[2], plan_settings(), seed()


def finished_if_known(name: tuple):
    """The server's finished plan named ``name`` (:func:`plan_key`) if it has one, else None:
    a session's own loop run from V0 with the same part, settings and seed ends exactly so
    (the loop is deterministic), so it can take that one instead of planning it again."""
    if name not in _finished_keys():
        return None
    part, world, _ = current()
    return finished_plan(name[0], part, world, *name[1:])


def page_start() -> None:
    """What every page does first (a page may be opened straight from its URL): start the
    sample parts' finished plans in the background once per server (:func:`warm_up`), and
    show the server's status (:func:`server_status`) at the foot of the sidebar."""
    if plan_cache.START_ERROR:  # the server's PLANNER_RESOLUTION: the app starts at 640x512
        st.error(f"{plan_cache.START_ERROR}. The app uses 640x512 until the server is started "
                 "again.")
    warm = os.environ.get("PLANNER_WARM_UP", "all")  # none: no background plans (tests)
    if warm != "none":
        from core.model.samples import sample_names

        names = sample_names()
        chosen = names if warm == "all" else [n for n in warm.split(",") if n in names]
        warm_up(tuple(sorted(chosen, key=lambda n: n != DEFAULT_SAMPLE)))
    st.sidebar.caption(server_status())


def warm_up(names: tuple) -> None:
    """Compute the finished plans of the sample parts ``names`` at the app's starting settings
    and seed 0 in the background (through the planner gate; read from disk where `make run`
    planned them), once per server, so that no first visitor waits for them."""
    _warming(tuple(names))


@st.cache_resource(show_spinner=False)
def _warming(names: tuple) -> threading.Thread:
    def work():
        for name in names:
            part, world = plan_cache.app_start(name)
            with planner_gate().hold():
                finished_plan(shared_key(part, ("sample", name)), part, world,
                              frozen(APP_DEFAULTS), 0)

    thread = threading.Thread(target=work, name="warm-up", daemon=True)
    thread.start()
    return thread


def plan_settings() -> tuple:
    """The session's settings as the finished plans' cache key: a setting at its declared
    default plans as if unset, so it is left out and a page opened by its URL shares the plan
    of one whose widgets wrote their defaults (the cell's are kept: a sample part's own
    defaults stand in for unset ones)."""
    declared = settings.declarations()
    return frozen({k: v for k, v in values().items()
                   if k.startswith("cell.") or v != declared[k].default})


def seed() -> int:
    return int(st.session_state.get("seed", 0))


def changed_settings(loop) -> list[str]:
    """The settings (dotted names) and part that changed since ``loop`` was planned."""
    now = values()
    names = sorted(n for n in set(now) | set(loop.values)
                   if now.get(n, settings.declarations()[n].default)
                   != loop.values.get(n, settings.declarations()[n].default))
    part, _, _ = current()
    if loop.part.name != part.name or not np.allclose(loop.part.placement, part.placement):
        names.append("the part or its placement")
    if loop.seed != seed():
        names.append(f"the seed (the plan's is {loop.seed})")
    return names


_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


MEMO_ENTRIES = 4  # results kept per plan (error maps of other settings, downloads)


def memo(owner, key, compute):
    """``compute()`` once per ``owner`` object (a plan) and ``key``, the last MEMO_ENTRIES
    keys of each owner kept; forgotten with the owner."""
    table = _MEMO.setdefault(owner, collections.OrderedDict())
    if key in table:
        table.move_to_end(key)
    else:
        table[key] = compute()
        while len(table) > MEMO_ENTRIES:
            table.popitem(last=False)
    return table[key]


@st.cache_resource(show_spinner=False, max_entries=3)
def calibration_for(resolution: str, seed: int):
    """(Calibration, TaskConstraints): the typical instrument calibrated at ``resolution``
    (WxH) with ``seed``, computed once per server."""
    from core.evaluation.calibration import TYPICAL_ERRORS, calibrate

    values = {**TYPICAL_ERRORS, **settings.parse_assignments([f"tc.resolution_px={resolution}"])}
    tc = settings.build("tc", values)
    return calibrate(build_sensor(tc, settings.build("sensor", values)),
                     settings.build("world", values), seed=seed), tc
