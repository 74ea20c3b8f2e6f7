"""Sphinx configuration of the needle-gym documentation (``make docs``: html and doctest, warnings as errors).

The pages are MyST Markdown; the API reference is autodoc from the docstrings. Four things are generated at build
time, never typed in: the environments' manuals (``_generated/env_manual.md`` and ``target3d_manual.md``, the class
docstrings of ``NeedleSteeringEnv`` and ``NeedleTarget3DEnv``, Markdown as Gymnasium's env docstrings are), the list
of subcommands (``_generated/cli.md``, from the parser) the shipped policies' table (``_generated/policies.md``, from
their records) and REPRODUCTION.md with its links made the site's (``_generated/reproduction.md``)."""

import inspect
import os
import re
import sys

import needle_gym

project = "needle-gym"
author = "the needle-gym developers"
copyright = "the needle-gym developers, MIT licence"
release = version = needle_gym.__version__
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.doctest",
              "sphinx.ext.napoleon", "sphinx.ext.viewcode"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "README.md"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 4
html_theme = "furo"
html_title = f"needle-gym {release}"
html_static_path = []
autosummary_generate = True
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = False
napoleon_numpy_docstring = False
doctest_global_setup = "import numpy as np\nimport gymnasium as gym\nimport needle_gym"

HERE = os.path.dirname(os.path.abspath(__file__))
_ROLE = re.compile(r":(mod|func|class|meth|attr|data|exc):`~?([^`]+)`")
_PIPES = re.compile(r"(?<![`\\|])\|([^|`\n]+?)\|(?![`|_])")


def _write(name: str, text: str) -> None:
    path = os.path.join(HERE, "_generated", name)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if not os.path.exists(path) or open(path).read() != text:
        with open(path, "w") as f:
            f.write(text)


def _env_manual(cls) -> str:
    """An env class docstring as a Markdown page: its ``## Section`` headings one level down, reST roles as
    MyST roles, ``double backticks`` as code."""
    doc = inspect.cleandoc(cls.__doc__)
    doc = _ROLE.sub(lambda m: f"{{py:{m.group(1)}}}`{m.group(2)}`", doc)
    doc = doc.replace("``", "`")
    doc = re.sub(r"::\n\n((?:    .*\n|\n)+)", lambda m: ":\n\n```\n" + inspect.cleandoc(m.group(1)) + "\n```\n\n",
                 doc + "\n")
    return "# The manual\n\n" + doc


def _cli_table() -> str:
    from needle_gym.cli.main import PASSTHROUGH, SUBCOMMANDS

    rows = ["| command | what it does |", "|---|---|"]
    rows += [f"| `needle-gym {name}` | {spec[0]} |" for name, spec in SUBCOMMANDS.items()]
    rows += [f"| `needle-gym {name}` | {short} |" for name, (_, short) in PASSTHROUGH.items()]
    return "\n".join(rows) + "\n"


def _rst_problems(text: str) -> list[str]:
    """What docutils says of ``text`` as reST (Sphinx's roles and directives stood in for by plain literals)."""
    import docutils.frontend
    import docutils.parsers.rst
    import docutils.utils

    text = re.sub(r":[\w:]+:`", "`", text)
    text = re.sub(r"^(\s*)\.\. [\w:-]+::.*$", r"\1..", text, flags=re.M)
    parser = docutils.parsers.rst.Parser()
    settings = docutils.frontend.get_default_settings(docutils.parsers.rst.Parser)
    settings.report_level, settings.halt_level, settings.warning_stream = 5, 5, False
    doc = docutils.utils.new_document("<docstring>", settings)
    problems = []
    doc.reporter.attach_observer(lambda msg: problems.append(msg) if msg["level"] >= 2 else None)
    parser.parse(text, doc)
    return problems


def _docstring(app, what, name, obj, options, lines):
    """Docstrings are reST with two Markdown habits: ``|x|`` for an absolute value (a substitution in reST) and
    Markdown tables (shown here as literal blocks). A docstring that is still not clean reST (its text laid out
    for the terminal's ``help()``) is shown as it is, preformatted, rather than mis-rendered."""
    _markdown_habits(lines)
    if _rst_problems("\n".join(lines)):
        lines[:] = ["::", ""] + ["    " + ln for ln in lines] + [""]


def _markdown_habits(lines):
    out, in_table = [], False
    for line in lines:
        if line.lstrip().startswith("|") and line.rstrip().endswith("|"):
            if not in_table:
                out += ["::", ""]
                in_table = True
            out.append("    " + line)
            continue
        if in_table:
            out.append("")
            in_table = False
        out.append(_PIPES.sub(lambda m: "\\|" + m.group(1) + "\\|", line))
    lines[:] = out


def _policies_table() -> str:
    from needle_gym.rl.records import policies_table

    return policies_table() + "\n"


def _reproduction() -> str:
    """REPRODUCTION.md with its links to MODEL.md pointed at the site's page of it."""
    with open(os.path.join(HERE, "..", "REPRODUCTION.md")) as f:
        return f.read().replace("](MODEL.md)", "](/model.md)")


def setup(app):
    _write("reproduction.md", _reproduction())
    from needle_gym.envs.single import NeedleSteeringEnv
    from needle_gym.target3d.single import NeedleTarget3DEnv

    _write("env_manual.md", _env_manual(NeedleSteeringEnv))
    _write("target3d_manual.md", _env_manual(NeedleTarget3DEnv))
    _write("policies.md", _policies_table())
    _write("cli.md", _cli_table())
    app.connect("autodoc-process-docstring", _docstring)


sys.dont_write_bytecode = True
