"""Builds a registered DemoGen env: the task env plus the point-cloud wrapper stack."""

from __future__ import annotations
