"""The built-in learners, by name: the one list a new method is added to.

Each entry is ``name: "module:Class"`` of this package; the module stays unimported until the
method is used (``roadmimic.agents`` resolves ``agents.BC`` through it, ``agents.registry``
builds ``METHODS`` from it). The calibration baselines are ``agents.baselines.BASELINE_AGENTS``.
"""

LEARNERS: dict[str, str] = {
    "bc": "bc:BC",
    "dagger": "dagger:DAgger",
    "apprenticeship": "apprenticeship:Apprenticeship",
    "maxent": "maxent:MaxEntIRL",
    "airl": "airl:AIRL",
    "gail": "gail:GAIL",
    "gaifo": "gaifo:GAIfO",
}
