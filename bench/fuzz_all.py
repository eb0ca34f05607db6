"""Every fuzzing target in one seeded pass: recipes, cell configs, run logs, the log index
and device replies, each tallied as (target, inputs tried, problems, first problem)."""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np

from bench import device_fuzz, fuzz
from cell.locate import shipped
from cell.recipe import load_cell, load_recipe

#: one row of the fuzzing table: target, inputs tried, problems found, the first problem
Tally = tuple[str, int, int, str]


def _tally(name: str, results: Iterable[str]) -> Tally:
    """An empty string is an input handled as it should be; anything else is a problem."""
    results = list(results)
    bad = [r for r in results if r]
    return name, len(results), len(bad), bad[0] if bad else ""


def fuzz_every_target(inputs: int, seed: int) -> list[Tally]:
    """``inputs`` mutated inputs per target, drawn from ``seed``, in a scratch folder that
    is removed afterwards (the signing key there too: never the cell's own)."""
    folder = fuzz.scratch()
    os.environ["TOUCH2INSERT_KEY_DIR"] = str(folder / "keys")
    rng = np.random.default_rng(seed)
    try:
        recipe_text = shipped("usb_c", "connectors").read_text()
        cell_text = shipped("sim", "cells").read_text()
        log = fuzz.sample_log(folder)
        index, lines = fuzz.sample_index(folder / "index-src")
        return [
            _tally("recipes", (fuzz.check_yaml_file(raw, rej, load_recipe, folder)
                               for _, raw, rej in fuzz.yaml_cases(recipe_text, rng, inputs))),
            _tally("cell configs", (fuzz.check_yaml_file(raw, rej, load_cell, folder)
                                    for label, raw, rej in fuzz.yaml_cases(cell_text, rng, inputs)
                                    if ".params." not in label)),
            _tally("run logs", (fuzz.check_log(fuzz.mutate_bytes(log, rng)[1], True, folder, log)
                                for _ in range(inputs))),
            _tally("log index", (fuzz.check_index(fuzz.mutate_bytes(index, rng)[1],
                                                  folder / "idx", lines)
                                 for _ in range(inputs))),
            _tally("device replies", (device_fuzz.check_device_reply(raw)
                                      for _, raw in device_fuzz.device_reply_cases(rng, inputs))),
        ]  # fmt: skip
    finally:
        fuzz.shutil_rm(folder)
