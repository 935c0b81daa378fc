"""Fine-tuning a simulation-trained residual policy on the arm (``dahl-gym finetune``, docs/finetune.md).

Two processes: the **actor** (:mod:`agents.finetune.actor`, numpy only) runs the 1 kHz
loop on the arm with the deployed controller and the policy's current weights, homes the
arm between episodes and streams transitions; the **learner**
(:mod:`agents.finetune.learner`, the ``rl`` extra) trains SB3 SAC/TQC on them and
publishes new weights, never blocking the loop. They share plain arrays
(:mod:`agents.finetune.shared`). ``import agents.finetune`` does not import torch.
"""

from .shared import SharedState

__all__ = ["FinetuneConfig", "FinetuneError", "Finetuner", "SharedState", "finetune"]


def __getattr__(
    name,
):  # the learner's names, imported when asked for (they need the rl extra only when run)
    if name in ("FinetuneConfig", "FinetuneError", "Finetuner", "finetune"):
        from . import learner

        return getattr(learner, name)
    raise AttributeError(name)
