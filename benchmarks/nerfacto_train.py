"""`ns-train nerfacto` and `ns-eval` with nerfacto's training rays sampled in the trainer's process, so that a
training is reproducible: stock nerfacto's ParallelDataManager samples them in a spawned process, whose random state
nerfstudio's seed does not reach (two trainings on one dataset then differ by up to 1.7 dB at 500 iterations on the
CPU). The datamanager is nerfstudio's VanillaDataManager with nerfacto's settings; the model, the trainer, the
evaluation and the arguments are nerfstudio's.

    .venv/bin/python benchmarks/nerfacto_train.py train --data DATASET [ns-train nerfacto's arguments ...]
    .venv/bin/python benchmarks/nerfacto_train.py eval --load-config RUN/config.yml --output-path SCORES.json
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import sys


def in_process(config):
    """A nerfstudio TrainerConfig whose datamanager is a VanillaDataManagerConfig with the same settings."""
    from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManagerConfig

    parallel = config.pipeline.datamanager
    shared = {f.name: getattr(parallel, f.name) for f in dataclasses.fields(VanillaDataManagerConfig)
              if f.name != "_target" and hasattr(parallel, f.name)}
    config.pipeline.datamanager = VanillaDataManagerConfig(**shared)
    return config


def train(args: list[str]) -> None:
    import tyro
    from nerfstudio.configs.method_configs import method_configs
    from nerfstudio.scripts.train import main

    config = in_process(copy.deepcopy(method_configs["nerfacto"]))
    choices = tyro.conf.SuppressFixed[tyro.conf.FlagConversionOff[  # as ns-train parses
        tyro.extras.subcommand_type_from_defaults({"nerfacto": config})]]
    main(tyro.cli(choices, args=["nerfacto", *args]))


def evaluate(args: list[str]) -> None:
    """ns-eval, which would set the saved run's datamanager back to nerfacto's ParallelDataManager."""
    import tyro
    from nerfstudio.scripts import eval as ns_eval
    from nerfstudio.utils.eval_utils import eval_setup

    ns_eval.eval_setup = functools.partial(eval_setup, update_config_callback=in_process)
    tyro.cli(ns_eval.ComputePSNR, args=args).main()


if __name__ == "__main__":
    {"train": train, "eval": evaluate}[sys.argv[1]](sys.argv[2:])
