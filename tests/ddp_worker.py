"""Run by tests/test_train.py under torchrun: train with graspsel.train.main and save this
rank's final weights, so the test can compare the ranks (not collected by pytest)."""

from __future__ import annotations

import os
import sys

import torch


def run() -> None:
    from graspsel.train.config import load_config
    from graspsel.train.loop import main

    config_path, data, out = sys.argv[1:4]
    torch.set_num_threads(1)
    config = load_config(config_path, sys.argv[4:])
    model = main(config, data, out)
    rank = int(os.environ.get("RANK", "0"))
    torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()},
               os.path.join(out, f"rank{rank}.pt"))


if __name__ == "__main__":
    run()
