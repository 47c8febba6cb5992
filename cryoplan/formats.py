"""Building blocks shared by every isur file format: strict frozen models and the generator stamp.

Every stage that may import cryoplan (bioheat, execute, cli) builds its file models on these;
sutureplan, which imports no other stage, keeps its own copy (``sutureplan/case.py``).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from cryoplan.version import git_describe, isur_version


class Strict(BaseModel):
    """Unknown keys are errors (pydantic ignores them by default); instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Generator(Strict):
    """Who wrote a file: the isur version and the source tree's git describe."""

    name: str = "isur"
    version: str
    git: str | None = None


def generator_stamp() -> Generator:
    return Generator(version=isur_version(), git=git_describe())
