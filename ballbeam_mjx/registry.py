"""The one table of controllers, modelled on MuJoCo Playground's suite registry (name ->
env and config, ``load``, ``register_environment``): name -> how to build the controller,
how to load its committed parameters, its label, and the tables it enters. Every job reads
it: the robustness suite (Table IV), Table V, the engine cross-check, ``make eval`` and the
report's labels, so a new controller is one :func:`register` call (docs/extending.md).

The builtin entries name their factories and loaders as ``"module:attribute"`` strings,
resolved when called (as gymnasium's ``entry_point``, and as this package registers its
Gymnasium env): results.py reads the labels, and the loaders live above it (they write
and read result files), so importing them here would be an import cycle. A registration
from outside may pass the callables themselves.

Which caps a table takes of an entry's committed parameters ({cap: params}): TIGHTEST (its
smallest: PID balances only there), RL_CAP (the RL row's cap, else its largest: LQR) or
EVERY cap of its file. The RL entry is the committed policy file, at its own cap.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
from typing import Any, Callable, Iterator, Mapping, Optional, Union

from .config import ConfigError

Ref = Union[str, Callable, None]  # "module:attribute", or the callable itself

# The tables an entry can enter (experiments/robustness.py, sensing_table.py, sim2sim.py).
ROBUSTNESS, SENSING, SIM2SIM = "robustness", "sensing", "sim2sim"
TABLES = (ROBUSTNESS, SENSING, SIM2SIM)
TIGHTEST, RL_CAP, EVERY, OWN = "tightest", "rl_cap", "every", "own"  # see the docstring


@dataclasses.dataclass(frozen=True)
class Entry:
    """One controller. ``factory(dt) -> Controller``; ``load(path=its default) -> {cap:
    params}`` from its committed file; ``row_params(row) -> params`` rebuilds a result row
    that carries ``row_field`` (``make eval``); ``row_fields(params) -> {field: value}`` adds
    fields to its Table V rows (the gains it ran with)."""

    name: str  # the rows' "controller" (results.RowKey.controller)
    label: str  # its name in every table and the report
    obs: str = "full"  # the observation it reads (observation.SUBSETS)
    show_obs: bool = True  # whether its label names the observation (PID reads its own)
    factory: Ref = None
    load: Ref = None
    tables: Mapping[str, str] = dataclasses.field(default_factory=dict)  # table -> caps rule
    row_field: Optional[str] = None
    row_params: Ref = None
    row_fields: Ref = None

    def call(self, what: str, *args, **kwargs) -> Any:
        """Call one of the entry's functions (``"factory"``, ``"load"``...)."""
        ref = getattr(self, what)
        if ref is None:
            raise KeyError(f"controller {self.name!r} has no {what}")
        return resolve(ref)(*args, **kwargs)


def resolve(ref: Ref) -> Callable:
    """A callable from a :data:`Ref` (a ``"module:attribute"`` string is imported now)."""
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


_PID, _LQR, _NOISE = ("ballbeam_mjx.design.pid_search", "ballbeam_mjx.design.lqr_design",
                      "ballbeam_mjx.design.sensor_noise")
_COMMITTED = "ballbeam_mjx.design.controllers"
_GAINS_FIELDS = f"{_COMMITTED}:gains_fields"
BUILTIN = (
    Entry("rl", "RL", load="ballbeam_mjx.policy:load_policy",
          tables={ROBUSTNESS: OWN, SENSING: OWN, SIM2SIM: OWN}),
    Entry("pid", "PID", obs="pid", show_obs=False, factory=f"{_PID}:CONTROLLER",
          load=f"{_PID}:load_gains", tables={ROBUSTNESS: TIGHTEST, SENSING: TIGHTEST,
                                              SIM2SIM: EVERY},
          row_field="gains", row_params=f"{_PID}:row_gains", row_fields=_GAINS_FIELDS),
    Entry("pid_filtered", "PID filtered", obs="pid", show_obs=False,
          factory=f"{_NOISE}:FILTERED_CONTROLLER", load=f"{_NOISE}:load_filtered_gains",
          tables={SENSING: EVERY}, row_fields=_GAINS_FIELDS),
    Entry("lqr", "LQR", factory=f"{_COMMITTED}:lqr_controller",
          load=f"{_LQR}:load_gains", tables={ROBUSTNESS: RL_CAP, SENSING: RL_CAP, SIM2SIM: RL_CAP},
          row_field="K", row_params=f"{_LQR}:row_gains"),
    Entry("lqg", "LQG", factory=f"{_COMMITTED}:lqg_controller",
          load=f"{_NOISE}:load_lqg", tables={SENSING: EVERY}, row_fields=f"{_NOISE}:lqg_fields"),
    Entry("brax_ppo", "Brax PPO", show_obs=False),  # a row of stock Brax PPO (rpo's networks)
)
_TABLE: dict[str, Entry] = {e.name: e for e in BUILTIN}


def register(entry: Entry) -> Entry:
    """Add a controller to every table its ``tables`` name (a name taken is an error)."""
    if entry.name in _TABLE:
        raise ValueError(f"a controller named {entry.name!r} is registered")
    unknown = set(entry.tables) - set(TABLES)
    if unknown:
        raise ValueError(f"{entry.name!r}: no table(s) {sorted(unknown)}; tables: {TABLES}")
    _TABLE[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove a registered controller (a builtin stays)."""
    if any(e.name == name for e in BUILTIN):
        raise ValueError(f"{name!r} is a builtin controller")
    _TABLE.pop(name)


@contextlib.contextmanager
def registered(entry: Entry) -> Iterator[Entry]:
    """``entry`` registered inside the block only (tests, a one-off study)."""
    register(entry)
    try:
        yield entry
    finally:
        unregister(entry.name)


def get(name: str) -> Optional[Entry]:
    """The entry of a rows' "controller" (None for one not registered)."""
    return _TABLE.get(name)


def entries(table: Optional[str] = None) -> list[Entry]:
    """Every registered entry (in registration order), or those entering ``table``."""
    return [e for e in _TABLE.values() if table is None or table in e.tables]


def label(name: str) -> str:
    """A controller's label (an unregistered name is its own)."""
    entry = _TABLE.get(name)
    return entry.label if entry else name


def shows_obs(name: str) -> bool:
    """Whether a controller's labels name its observation (unregistered: yes)."""
    entry = _TABLE.get(name)
    return entry.show_obs if entry else True


def caps(entry: Entry, table: str, available, rl_cap) -> list:
    """The caps of ``available`` (an entry's {cap: params} keys) that ``table`` takes."""
    rule, have = entry.tables[table], sorted(available)
    if not have:
        raise ConfigError(f"the {entry.label} file has no gains: see docs/extending.md")
    if rule == TIGHTEST:
        return have[:1]
    if rule == RL_CAP:
        return [rl_cap if rl_cap in have else have[-1]]
    return have
