"""NETSPEC: the network that ``cpsmc network`` simulates with ns-3, validated in full
before ns-3 runs.

A NETSPEC is a TOML file: ``kind`` picks the network, the table of that name sets it up,
and the top-level keys set how the loop's traffic is timed and turned into delays.
Tables of the other kinds may be there too (one file can hold every kind); they are
checked and unused. Every key has a default, listed in :data:`KEYS` and in
docs/network.md; an unknown key, a value of the wrong type or out of range, or a
topology that cannot be built is one :class:`~cpsmc.errors.ScenarioError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..._records import Record
from ..._validation import parse_toml, read_text
from ...errors import ScenarioError

__all__ = ["NetSpec", "KINDS", "KEYS", "TOP_KEYS", "load_netspec", "parse_netspec"]

KINDS: tuple[str, ...] = ("p2p", "csma", "wifi", "lrwpan", "lte")

_LINK = {
    "rate_bps": 1e6,  # the link's data rate
    "delay_s": 0.002,  # propagation delay
    "queue_packets": 100,  # the device's drop-tail queue (the only buffer: no queue disc)
    "cross_load": 0.0,  # mean cross traffic, a fraction of rate_bps (0: none)
    "cross_kind": "poisson",  # "poisson" or "onoff" (exponential on and off times)
    "cross_bytes": 1000,  # datagram size of the cross traffic
    "cross_on_s": 0.1,  # mean on time of "onoff"
    "cross_off_s": 0.1,  # mean off time of "onoff"
}

#: Each kind's table: its keys and their defaults.
KEYS: dict[str, dict[str, Any]] = {
    "p2p": dict(_LINK),
    "csma": {**_LINK, "rate_bps": 1e7, "delay_s": 1e-6, "nodes": 2},
    "wifi": {
        "standard": "n",  # "a" | "n" (5 GHz, 20 MHz) | "ac"
        "stations": 5,  # contending stations besides the loop's own two nodes
        "distance_m": 10.0,  # from the access point (the controller) to every station
        "background_pps": 100.0,  # uplink background datagrams per second per station
        "background_bytes": 1000,
        "rate_manager": "ideal",  # "ideal" | "minstrel" | "constant"
        "data_mode": "",  # the mode of "constant" (default OfdmRate6Mbps, HtMcs0, VhtMcs0)
        "loss_model": "log-distance",  # "log-distance" | "friis" | "range"
        "loss_exponent": 3.0,  # of "log-distance"
        "max_range_m": 250.0,  # of "range"
    },
    "lrwpan": {
        "nodes": 2,  # the plant, the controller (the PAN coordinator) and nodes - 2 others
        "distance_m": 10.0,  # from the coordinator to every other node
        "background_pps": 0.0,  # datagrams per second from each other node to the coordinator
        "background_bytes": 50,
        "min_be": 3,  # unslotted CSMA/CA: macMinBE
        "max_be": 5,  # macMaxBE
        "max_backoffs": 4,  # macMaxCSMABackoffs
        "max_frame_retries": 3,  # macMaxFrameRetries
    },
    "lte": {
        "stations": 0,  # other user equipments besides the plant's
        "distance_m": 100.0,  # from the eNodeB to every user equipment
        "background_pps": 0.0,  # uplink datagrams per second from each other user
        "background_bytes": 1000,
        "core_delay_s": 0.001,  # one-way delay from the packet gateway to the controller
    },
}

#: The top-level keys: the loop's timing and the rule that turns receive times into delays.
TOP_KEYS: dict[str, Any] = {
    "kind": "p2p",
    "seed": 1,  # the ns-3 run number is seed + 1 (overridden by --seed)
    "phase_c": 0.25,  # the controller reads its state packets and sends, in periods after k T
    "phase_a": 0.7,  # the actuator reads its sequences, in periods after k T
    "warmup_steps": 50,  # steps of loop traffic before step 0 (their packets count as held)
    "settle_s": 1.0,  # seconds of simulation before the warm-up (association, attach)
    "drain_s": 1.0,  # seconds simulated after the last step, for late packets
    "tau_max": -1,  # each link's tau_max; -1: the delay quantile below
    "rho_max": -1,  # each link's rho_max; -1: the longest dropout run of the trace
    "tau_quantile": 0.99,  # tau_max = the smallest delay that covers this share of arrivals
    "signed": True,  # datagrams carry the real loop's 16-byte tag (its size with a key)
}

_CHOICES = {
    "cross_kind": ("poisson", "onoff"),
    "standard": ("a", "n", "ac"),
    "rate_manager": ("ideal", "minstrel", "constant"),
    "loss_model": ("log-distance", "friis", "range"),
    "kind": KINDS,
}

# (minimum, maximum, minimum excluded) of the numeric keys
_RANGES: dict[str, tuple[float, float, bool]] = {
    "rate_bps": (0.0, 1e12, True),
    "delay_s": (0.0, 10.0, False),
    "queue_packets": (1, 10**6, False),
    "cross_load": (0.0, 10.0, False),
    "cross_bytes": (1, 65507, False),
    "cross_on_s": (0.0, 1e3, True),
    "cross_off_s": (0.0, 1e3, True),
    "nodes": (2, 1000, False),
    "stations": (0, 1000, False),
    "distance_m": (0.0, 1e5, True),
    "background_pps": (0.0, 1e5, False),
    "background_bytes": (1, 65507, False),
    "loss_exponent": (1.0, 10.0, False),
    "max_range_m": (0.0, 1e6, True),
    "min_be": (0, 8, False),
    "max_be": (3, 8, False),
    "max_backoffs": (0, 5, False),
    "max_frame_retries": (0, 7, False),
    "core_delay_s": (0.0, 10.0, False),
    "seed": (0, 2**31 - 2, False),
    "phase_c": (0.0, 1.0, False),
    "phase_a": (0.0, 1.0, True),
    "warmup_steps": (0, 10**6, False),
    "settle_s": (0.0, 3600.0, False),
    "drain_s": (0.0, 3600.0, False),
    "tau_max": (-1, 1000, False),
    "rho_max": (-1, 100000, False),
    "tau_quantile": (0.0, 1.0, True),
}


@dataclass(frozen=True)
class NetSpec(Record):
    """A validated NETSPEC.

    Parameters
    ----------
    kind : {"p2p", "csma", "wifi", "lrwpan", "lte"}
        The network.
    options : dict
        The kind's table, every key filled in (:data:`KEYS`).
    top : dict
        The top-level keys, every one filled in (:data:`TOP_KEYS`).
    """

    kind: str
    options: dict[str, Any] = field(default_factory=dict)
    top: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        options = _check_table(self.kind, {**KEYS[self.kind], **self.options}, f"[{self.kind}]")
        top = _check_table("top", {**TOP_KEYS, **self.top, "kind": self.kind}, "NETSPEC")
        _check_topology(self.kind, options, top)
        object.__setattr__(self, "options", options)
        object.__setattr__(self, "top", top)

    @property
    def seed(self) -> int:
        """The seed of the run."""
        return int(self.top["seed"])

    def with_seed(self, seed: int) -> NetSpec:
        """The same network with another seed (``--seed``).

        Parameters
        ----------
        seed : int
            The new seed, 0 .. 2**31 - 2.
        """
        return NetSpec(self.kind, dict(self.options), {**self.top, "seed": seed})

    def with_options(self, **changes: Any) -> NetSpec:
        """The same network with some of the kind's keys changed (a network sweep).

        Parameters
        ----------
        **changes
            Keys of the kind's table and their new values.
        """
        return NetSpec(self.kind, {**self.options, **changes}, dict(self.top))

    def to_dict(self) -> dict[str, Any]:
        """The spec as the TOML it came from, every default filled in."""
        return {**self.top, self.kind: dict(self.options)}


def _check_value(key: str, value: Any, default: Any, where: str) -> Any:
    name = f"{where} {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"{name} = {value!r} must be true or false")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ScenarioError(f"{name} = {value!r} must be a string")
        choices = _CHOICES.get(key)
        if choices is not None and value not in choices:
            raise ScenarioError(f"{name} = {value!r} but must be one of {', '.join(map(repr, choices))}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{name} = {value!r} must be a number")
    if isinstance(default, int) and not isinstance(value, int):
        if not float(value).is_integer():
            raise ScenarioError(f"{name} = {value!r} must be an integer")
        value = int(value)
    low, high, open_low = _RANGES[key]
    if value != value or value < low or value > high or (open_low and value == low):
        bound = f"> {low}" if open_low else f">= {low}"
        raise ScenarioError(f"{name} = {value!r} but must be {bound} and <= {high:g}")
    return float(value) if isinstance(default, float) else value


def _check_table(kind: str, table: dict[str, Any], where: str) -> dict[str, Any]:
    defaults = TOP_KEYS if kind == "top" else KEYS[kind]
    unknown = sorted(set(table) - set(defaults))
    if unknown:
        raise ScenarioError(
            f"{where} has an unknown key {unknown[0]!r}; its keys are {', '.join(sorted(defaults))}"
        )
    return {key: _check_value(key, table[key], defaults[key], where) for key in defaults}


#: The rates ``rate_manager = "constant"`` may fix, per standard (one spatial stream).
DATA_MODES = {
    "a": tuple(f"OfdmRate{rate}Mbps" for rate in (6, 9, 12, 18, 24, 36, 48, 54)),
    "n": tuple(f"HtMcs{index}" for index in range(8)),
    "ac": tuple(f"VhtMcs{index}" for index in range(10)),
}


def _check_topology(kind: str, options: dict[str, Any], top: dict[str, Any]) -> None:
    if not top["phase_c"] < top["phase_a"]:
        raise ScenarioError(
            f"NETSPEC phase_a = {top['phase_a']} must come after phase_c = {top['phase_c']}: the "
            "actuator reads a sequence after the controller sends it in the same period"
        )
    if top["rho_max"] >= 0 and top["tau_max"] < 0:
        raise ScenarioError("NETSPEC rho_max is set but tau_max is not: give tau_max too, or neither")
    if kind == "lrwpan" and options["min_be"] > options["max_be"]:
        raise ScenarioError(
            f"[lrwpan] min_be = {options['min_be']} is above max_be = {options['max_be']}; "
            "the backoff exponent starts at min_be and grows to max_be"
        )
    if (
        kind == "wifi"
        and options["data_mode"]
        and options["data_mode"] not in DATA_MODES[options["standard"]]
    ):
        # written into the program's key-value configuration: only a mode of the standard
        raise ScenarioError(
            f"[wifi] data_mode = {options['data_mode']!r} is not a mode of 802.11{options['standard']}; "
            f"give one of {', '.join(DATA_MODES[options['standard']])}, or leave it empty"
        )
    if kind == "wifi" and options["loss_model"] == "range" and options["distance_m"] > options["max_range_m"]:
        raise ScenarioError(
            f"[wifi] distance_m = {options['distance_m']} is beyond max_range_m = "
            f"{options['max_range_m']}: no frame would reach the access point"
        )


def parse_netspec(data: dict[str, Any], what: str = "NETSPEC") -> NetSpec:
    """A :class:`NetSpec` from a parsed TOML document.

    Parameters
    ----------
    data : dict
        The document.
    what : str
        Its name in error messages.
    """
    kind = data.get("kind", TOP_KEYS["kind"])
    if kind not in KINDS:
        raise ScenarioError(f"{what}: kind = {kind!r} but must be one of {', '.join(map(repr, KINDS))}")
    tables = {key: value for key, value in data.items() if isinstance(value, dict)}
    for name, table in tables.items():
        if name not in KINDS:
            raise ScenarioError(
                f"{what} has an unknown table [{name}]; the tables are {', '.join(f'[{k}]' for k in KINDS)}"
            )
        _check_table(name, {**KEYS[name], **table}, f"{what}: [{name}]")
    top = {key: value for key, value in data.items() if not isinstance(value, dict)}
    return NetSpec(str(kind), dict(tables.get(kind, {})), top)


def load_netspec(path: str | Path) -> NetSpec:
    """Read and validate a NETSPEC file.

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.

    Raises
    ------
    ScenarioError
        At the first unknown key, wrong value or impossible topology, before ns-3 runs.
    """
    path = Path(path)
    what = f"NETSPEC {path}"
    return parse_netspec(parse_toml(read_text(path, "NETSPEC", ScenarioError), what, ScenarioError), what)
