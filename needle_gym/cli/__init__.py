"""The ``needle-gym`` command (``[project.scripts]`` in pyproject.toml): :func:`~needle_gym.cli.main.main`, its
subcommands in :mod:`~needle_gym.cli.studies` and :mod:`~needle_gym.cli.bench`, what they share in
:mod:`~needle_gym.cli.arguments`. ``python -m needle_gym.cli`` runs it without the console script."""

from needle_gym.cli.main import SUBCOMMANDS, build_parser, main

__all__ = ["main", "build_parser", "SUBCOMMANDS"]
