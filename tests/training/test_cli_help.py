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
