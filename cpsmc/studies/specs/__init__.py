"""The shipped studies: campaign specs run by ``cpsmc study NAME --out DIR``.

Each has a page under ``docs/studies/`` with the question, the setting, the figures and
the answer with its uncertainty, from a full run committed beside it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ...errors import CPSMCError

#: Name -> the question it answers (``cpsmc study --help`` lists them).
STUDIES: dict[str, str] = {
    "paper-claims": "the paper's Sec. IV claims over 1000 delay realizations, N = 12 and N = M = 9, both compositions",
    "delay-bounds": "PSMC and #1 as the delay bounds tau_max, rho_max grow past M - 1 (lossy links)",
    "constrained-actuators": "QP vs clipped closed form under input and rate limits, DAQP and OSQP",
    "robustness": "model mismatch and disturbance, with and without error feedback",
    "state-bounds": "how often the loop breaks a hard or soft state bound the QP plans with, as the delay grows",
    "baselines": "PSMC, #1 and #2 against packetized and networked predictive control, lossy links and mismatch",
}


#: Studies that are programs rather than campaign specs (``cpsmc study NAME`` runs them).
PROGRAM_STUDIES: dict[str, str] = {
    "markov-validity": "the loop on raw ns-3 traces against the loop on traces drawn from the chains fitted "
    "to them, over Ethernet, Wi-Fi and 802.15.4 networks",
    "input-latency": "what ignoring the actuator's latency within the period costs (the input applied at "
    "kT + tau), modelled exactly against ignored, with and without error feedback",
    "tuned-baselines": "when does PSMC win? PSMC, PPC and NPC each tuned for the same cost, under mismatch, "
    "disturbances, actuator lag, input limits and lossier channels",
}


def study_path(name: str) -> Path:
    """Path of a shipped study's campaign spec.

    Parameters
    ----------
    name : str
        A shipped study's name.
    """
    if name not in STUDIES:
        raise CPSMCError(f"study {name!r} is not one of {', '.join([*STUDIES, *PROGRAM_STUDIES])}")
    return Path(str(resources.files("cpsmc.studies.specs").joinpath(f"{name}.toml")))
