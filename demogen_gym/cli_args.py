"""Argument checks shared by the command-line scripts (one message, one place)."""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym

__all__ = ["env_kwargs_arg", "registered_env_arg"]


def env_kwargs_arg(parser: argparse.ArgumentParser, text: str) -> dict[str, Any]:
    """``--env-kwargs`` as a dict; a parser error (exit 2) naming the problem otherwise."""
    try:
        value = json.loads(text)
        if not isinstance(value, dict):
            raise ValueError("not a JSON object")
    except ValueError as err:
        parser.error(f"--env-kwargs must be a JSON object: {err}")
    return value


def registered_env_arg(parser: argparse.ArgumentParser, env_id: str) -> str:
    """``--env``, checked against Gymnasium's registry; a parser error listing the DemoGen ids otherwise."""
    if env_id not in gym.registry:
        parser.error(
            f"unknown env id {env_id!r}; DemoGen ids: {sorted(k for k in gym.registry if k.startswith('DemoGen/'))}"
        )
    return env_id
