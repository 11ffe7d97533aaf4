"""The README's "Using the pieces" snippet runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def _snippet(section: str) -> str:
    text = README.read_text()
    start = text.index(f"## {section}\n")
    block = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert block is not None, f"no python block under '## {section}'"
    end = text.find("\n## ", start + 1)
    assert end == -1 or start + block.start() < end, f"the python block is not in '## {section}'"
    return block.group(1)


def test_using_the_pieces_snippet_runs():
    from torchrl_wamopd.modules import has_lora
    from torchrl_wamopd.objectives import OPDLoss

    ns: dict = {}
    exec(compile(_snippet("Using the pieces"), str(README), "exec"), ns)
    try:
        assert ns["card"]["task"] == "PushCube-v1"
        student = ns["student"]
        assert has_lora(student)
        trainable = [n for n, p in student.named_parameters() if p.requires_grad]
        assert trainable and all("lora_" in n for n in trainable), trainable
        assert isinstance(ns["loss"], OPDLoss)
        assert ns["collector"].frames_per_batch == 160
        env = ns["env_fn"]()
        try:
            td = env.reset()
            assert td["pixels"].shape[-3:] == (64, 64, 3)
        finally:
            env.close()
    finally:
        ns["collector"].shutdown()


def test_experiment_configs_are_complete():
    """Every release attempt's config.json loads, with the values its card records."""
    import dataclasses
    import json

    from torchrl_wamopd.trainers import ReleaseConfig
    from torchrl_wamopd.trainers.config_tree import flat_view

    fields = {f.name for f in dataclasses.fields(ReleaseConfig)} | set(ReleaseConfig.flat_keys())
    configs = sorted((README.parent / "experiments").glob("*/*/config.json"))
    assert len(configs) >= 27
    for path in configs:
        data = json.loads(path.read_text())
        # a record written before a field existed lacks it (it loads with the default)
        assert set(data) <= fields, f"{path}: unknown fields {sorted(set(data) - fields)}"
        card = json.loads((path.parent / "card.json").read_text())
        # the card is the authority: every field it records has that value here
        cfg = ReleaseConfig.from_dict(data).flat_dict()
        recorded = flat_view(card["release_config"])  # newer cards hold the nested layout
        assert {k: cfg[k] for k in recorded} == recorded, path


def test_readme_is_short_and_for_users():
    """At most 150 lines, none over 120 characters; the results table has <= 6 columns."""
    lines = README.read_text().splitlines()
    assert len(lines) <= 150, len(lines)
    long = [i + 1 for i, line in enumerate(lines) if len(line) > 120]
    assert not long, f"README lines over 120 characters: {long}"
    text = README.read_text()
    start = text.index("## Results\n")
    table = [ln for ln in text[start:].split("\n## ")[0].splitlines() if ln.startswith("|")]
    assert table, "no results table"
    assert all(ln.count("|") - 1 <= 6 for ln in table), table[0]
    assert lines[2] == "```bash" or "make quickstart" in "\n".join(lines[:6])
