"""Identify your own arm: experiments through the sample interface, fits, the model file.

    dahl-gym identify --backend sim --scenario paper-lab-io --out my_arm/
    make_controller("pd-dahl", model="my_arm/model.yaml")

:mod:`.experiments` (plans, the tracking loop, logs), :mod:`.fits` (friction curve,
presliding, rigid body; scipy, imported when a fit runs), :mod:`.model_file` (the
``model.yaml`` format; numpy and PyYAML only, what the controllers load), :mod:`.report`
(the whole identification: fits, validation, figures, an output folder written
atomically). docs/identification.md describes them.
"""

from __future__ import annotations

from .model_file import Estimate, IdentifiedModel, ModelFileError, load_model

__all__ = ["Estimate", "IdentifiedModel", "ModelFileError", "load_model"]
