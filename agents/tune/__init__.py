"""``dahl-gym tune`` (docs/tune.md): identification, ranges from it, the tuned classical
reference, training in simulation, fine-tuning on the arm and a paired acceptance test, by
one command. :mod:`.ranges`, :mod:`.acceptance` and :mod:`.classical` need numpy (and
scipy) only; :mod:`.pipeline` trains (the ``rl`` extra) when it runs."""

from .pipeline import STAGES, TuneConfig, TuneError, Tuner

__all__ = ["STAGES", "TuneConfig", "TuneError", "Tuner"]
