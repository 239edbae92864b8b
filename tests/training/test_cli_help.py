"""Every `bagdyn` option says what it does."""

from __future__ import annotations

import argparse

from bag_dynamics_training.cli import build_parser


def test_every_option_of_every_command_has_help():
    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"{name} {'/'.join(action.option_strings) or action.dest}"
               for name, sub in commands.choices.items() for action in sub._actions
               if not isinstance(action, argparse._HelpAction) and not action.help]  # fmt: skip
    assert not missing, missing


def test_the_zoo_help_states_zoo_configs_defaults():
    """The zoo's options default to None (ZooConfig holds the defaults); their help must say ZooConfig's."""
    import re

    from bag_dynamics_training.zoo.config import ZooConfig

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in commands.choices["zoo"]._actions}
    c = ZooConfig()
    stated = {"counts": " ".join(map(str, c.counts)), "ppm_epochs": c.ppm_epochs, "apm_epochs": c.apm_epochs,
              "batches": c.batches, "steps": c.steps, "seed": c.seed, "spacing": c.sim.shape.spacing,
              "device": c.device}  # fmt: skip
    for dest, value in stated.items():
        assert re.search(rf"\(default {re.escape(str(value))}\)", helps[dest]), (dest, helps[dest], value)
    assert c.ppm == ZooConfig(ppm=c.ppm).ppm and "default.json" in helps["ppm_config"]
