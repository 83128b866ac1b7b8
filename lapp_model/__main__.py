"""LACO's command line.

    python -m lapp_model fit -c configs/laco_rgb_quick.yaml          # LightningCLI: fit / validate / test
    python -m lapp_model export --ckpt CKPT --out models/NAME    # safetensors + config.json

``fit`` and friends are LightningCLI's own (its argument errors, its exit codes), and like ``export``
they report a user's mistake that LightningCLI meets (a ``--model.init_from`` that is no export, a
``--ckpt_path`` that is no LAPP checkpoint) in one line (``lapp_data.cli.user_errors``; ``-v``: the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from lapp_data.cli import user_errors


@user_errors
def export_main(argv: list[str] | None = None) -> int:
    """``export``: a bad checkpoint or path is one line on stderr and exit 1 (``-v``: the traceback)."""
    # heavy: torch and lightning (training.checkpoint); `python -m lapp_model --help` stays instant
    from lapp_model.training.checkpoint import CheckpointError, export_checkpoint

    parser = argparse.ArgumentParser(
        prog="python -m lapp_model export", description="Export a trained checkpoint.",
        epilog="The checkpoint is read with torch.load(weights_only=True): tensors, plain containers and LAPP's "
               "config types only, so a checkpoint that asks to run code is refused, not run.")
    parser.add_argument("--ckpt", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--shards", type=Path, help="dataset the model was trained on (default: from the checkpoint)")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of an error")
    args = parser.parse_args(argv)
    if not args.ckpt.is_file():
        raise CheckpointError(f"--ckpt {args.ckpt}: no such checkpoint")
    out = export_checkpoint(args.ckpt, args.out, args.shards)
    print(f"exported {args.ckpt} -> {out}")
    return 0


VERBOSE_FLAGS = ("-v", "--verbose")
"""``user_errors``' flag for the traceback; LightningCLI has no such option, so it is taken out of its arguments."""


@user_errors
def lightning_main(argv: list[str] | None = None) -> int:
    """fit / validate / test / predict: a user error (``ModelLoadError``, ``CheckpointError``, ...) is one line
    on stderr and exit 1, as for every stage; LightningCLI's own argument errors keep their exit 2."""
    if argv is None:  # the command line: LightningCLI reads sys.argv itself (given both, it warns)
        sys.argv[1:] = [word for word in sys.argv[1:] if word not in VERBOSE_FLAGS]
    else:
        argv = [word for word in argv if word not in VERBOSE_FLAGS]
    cli_main(argv)
    return 0


def cli_main(argv: list[str] | None = None):
    # heavy: lightning (and torch), only when LightningCLI runs
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

    # heavy: the training modules pull torch and lightning
    from lapp_model.training.checkpoint import CHECKPOINT_TYPES, check_resume_checkpoint
    from lapp_model.training.datamodule import LacoDataModule
    from lapp_model.training.module import LacoTrainingModule

    class LappCLI(LightningCLI):
        def parse_arguments(self, parser, args) -> None:
            """Check ``--ckpt_path`` as soon as it is known, before LightningCLI reads the checkpoint's
            hyper-parameters (a raw ``UnpicklingError`` there) and before a model or dataset is built."""
            super().parse_arguments(parser, args)
            subcommand = self.config.get("subcommand")
            if subcommand:
                check_resume_checkpoint(self.config[subcommand].get("ckpt_path"))

    class SaveConfigBesideOutputs(SaveConfigCallback):
        """The full resolved config goes beside the run and beside its checkpoints.

        Loggers such as DVCLive have no ``log_dir``, so the standard place is not used.
        """

        def save_config(self, trainer, pl_module, stage: str) -> None:
            if not trainer.is_global_zero:
                return
            dirs = {Path(trainer.default_root_dir)}
            dirs |= {Path(cb.dirpath) for cb in trainer.callbacks if isinstance(cb, ModelCheckpoint) and cb.dirpath}
            for directory in dirs:
                directory.mkdir(parents=True, exist_ok=True)
                self.parser.save(self.config, str(directory / self.config_filename), skip_none=False,
                                 overwrite=True, multifile=self.multifile)

    # LacoDataModule shards its loaders by rank itself (lapp_model.training.samplers.RankShard): Lightning's
    # DistributedSampler injection cannot handle its batch sampler and would shard the others twice.
    # Lightning's own checkpoint load allows what check_resume_checkpoint allowed: our config types too.
    with torch.serialization.safe_globals(list(CHECKPOINT_TYPES)):
        return LappCLI(LacoTrainingModule, LacoDataModule, args=argv,
                       trainer_defaults={"use_distributed_sampler": False},
                       save_config_callback=SaveConfigBesideOutputs,
                       save_config_kwargs={"overwrite": True, "save_to_log_dir": False})


USAGE = """usage: python -m lapp_model {fit,validate,test,predict,export} ...

Train, check and export LACO models.

commands:
  fit, validate, test, predict
                 LightningCLI over LacoTrainingModule and LacoDataModule, configured by YAML:
                 python -m lapp_model fit -c configs/laco_rgbd_quick.yaml [--trainer.max_steps N ...]
                 (python -m lapp_model fit --help lists every option)
  export         a trained checkpoint -> models/NAME (safetensors + config.json), what
                 lapp_model.load and the planners read:
                 python -m lapp_model export --ckpt CKPT --out models/NAME [--shards DIR]

Evaluation (the paper's tables) is python -m lapp_model.evaluation --help.
"""
"""The top-level help, printed without importing Lightning (which alone takes seconds)."""


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(USAGE, end="")
        return 0 if args else 2
    if args[0] == "export":
        return export_main(args[1:])
    return lightning_main(argv)


if __name__ == "__main__":
    sys.exit(main())
