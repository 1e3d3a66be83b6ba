"""The README's Python training loop runs as printed (two steps instead of its 10 000)."""

import re

import torch

from torch_support import REPO


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    section = text[text.index("## From Python") :]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README's Python section has no ```python block"
    return match.group(1)


def test_the_readme_training_loop_runs_and_steps_the_optimizer():
    code = readme_example()
    assert "range(10_000)" in code, "the loop's length changed: update this test"
    namespace: dict = {}
    exec(compile(code.replace("range(10_000)", "range(2)"), "README.md", "exec"), namespace)
    assert namespace["step"] == 1
    assert torch.isfinite(namespace["loss"]).item()
    adam = namespace["opt"]
    steps = [int(s["step"]) for s in adam.state.values()]
    assert steps and all(s == 2 for s in steps), "Adam did not take the loop's two steps"
