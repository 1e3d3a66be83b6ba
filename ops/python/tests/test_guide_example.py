"""docs/python.md's training loop runs as printed (two steps instead of its 10 000)."""

import re

import torch

from torch_support import REPO


def guide_example() -> str:
    text = (REPO / "docs" / "python.md").read_text()
    section = text[text.index("## Training from Python") :]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "docs/python.md's training section has no ```python block"
    return match.group(1)


def test_the_guides_training_loop_runs_and_steps_the_optimizer():
    code = guide_example()
    assert "range(10_000)" in code, "the loop's length changed: update this test"
    namespace: dict = {}
    exec(compile(code.replace("range(10_000)", "range(2)"), "docs/python.md", "exec"), namespace)
    assert namespace["step"] == 1
    assert torch.isfinite(namespace["loss"]).item()
    adam = namespace["opt"]
    steps = [int(s["step"]) for s in adam.state.values()]
    assert steps and all(s == 2 for s in steps), "Adam did not take the loop's two steps"
