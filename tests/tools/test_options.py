"""A verb's parsed options become its typed request one way: the same name, the same field."""

import argparse
from dataclasses import dataclass

import pytest

from tools.commands._options import add_run_options, request_from_args


@dataclass
class _Request:
    scenario: str
    seed: int = 1
    overrides: tuple = ()
    progress: bool = False


def _args(*argv):
    p = argparse.ArgumentParser()
    add_run_options(p, "seconds")
    return p.parse_args(list(argv))


def test_fields_take_the_options_of_the_same_name_and_given_wins():
    args = _args("leg-step", "--seed", "9", "--set", "mpc.np=5", "--controller", "pi")
    req = request_from_args(_Request, args, progress=True)
    assert req == _Request("leg-step", 9, ["mpc.np=5"], True)  # controller: no such field
    assert request_from_args(_Request, args, scenario="hold").scenario == "hold"


def test_a_given_name_the_request_lacks_is_an_error():
    with pytest.raises(TypeError):
        request_from_args(_Request, _args(), sede=3)
