"""The README's quick example runs as printed."""

import pathlib
import re


def test_readme_quick_example_runs():
    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    block = re.search(r"## Quick example\n\n```python\n(.*?)```", text, re.S).group(1)
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)
    assert scope["info"]["state"].shape == (1024, 3)
    assert scope["done"] and scope["bfl"].u_max == 0.5
