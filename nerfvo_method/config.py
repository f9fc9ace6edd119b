"""Entry point of the `nerfvo` method for nerfstudio.

nerfstudio imports every plugin for every `ns-*` command, so a failure here must not break the others: the
method is built inside a guard, and an import failure yields a placeholder that says what went wrong."""

from __future__ import annotations

import logging

from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.plugins.types import MethodSpecification


def _build() -> MethodSpecification:
    try:
        from nerfvo_method.method import build_method
        from nerfvo_method.offline import allow_nerfstudio_checkpoints

        # nerfstudio 1.1.5 loads checkpoints with torch.load's default, weights_only since torch 2.6, which refuses
        # the numpy scalars they hold: with this, every ns-* command here (ns-eval, ns-viewer, ns-export on nerfacto
        # trained from `nerfvo-process`) reads them. nerfstudio loads this plugin for each such command.
        allow_nerfstudio_checkpoints()
        return build_method()
    except Exception as err:  # noqa: BLE001 - reported, never raised into other ns-* commands
        logging.getLogger(__name__).warning("nerfvo could not be loaded: %s", err)
        return MethodSpecification(
            config=TrainerConfig(method_name="nerfvo"), description=f"nerfvo (unavailable: {err})"
        )


nerfvo_method = _build()
