"""The docs' examples run: every ```python block of README.md and docs/*.md is executed, each
in a fresh namespace, so that an example that no longer works fails the suite. (Quoted
source, such as the loop in docs/pfem.md, is fenced as ```py and not run.)"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
EXAMPLES = [(doc, i, code) for doc in DOCS for i, code in enumerate(BLOCK.findall(doc.read_text()))]


def test_the_docs_have_examples_to_run():
    assert any(doc.name == "forms.md" for doc, _, _ in EXAMPLES)


@pytest.mark.parametrize("doc, i, code", EXAMPLES,
                         ids=[f"{d.name}-{i}" for d, i, _ in EXAMPLES])  # fmt: skip
def test_a_docs_example_runs(doc, i, code):
    exec(compile(code, f"{doc.name}, python block {i}", "exec"), {"__name__": "__docs__"})


@pytest.mark.parametrize("name", ["bingham_channel.py", "bingham_channel.toml"])
def test_the_worked_example_quotes_its_case_files_as_they_are(name):
    """docs/forms.md's "Your own fluid in 30 lines" prints the case and its module whole: a
    change to either must reach the docs, and the fluid's module stays within 30 lines."""
    text = (ROOT / "cases" / name).read_text()
    fence = "```py\n" if name.endswith(".py") else "```toml\n"
    assert fence + text + "```" in (ROOT / "docs" / "forms.md").read_text()
    if name.endswith(".py"):
        assert len(text.splitlines()) <= 30
