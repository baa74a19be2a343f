"""The project's own documents: self-contained (no links out of the repository, none broken), and the
benchmark page regenerable section by section."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "mission" / "data" / "README.md"]


def _bench_docs():
    spec = importlib.util.spec_from_file_location("docs_section", ROOT / "bench" / "docs_section.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_is_short_and_starts_with_the_two_commands() -> None:
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    assert blocks[0].strip() == "pip install -e . && utm-gcs demo"
    assert blocks[1].strip() == "python -m pip install -q -e '.[test]' && python -m pytest -q"
    assert blocks[1].strip() in (ROOT / ".ci" / "run").read_text()  # CI runs what the README says


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_documents_link_only_to_files_that_exist_in_the_repository(doc: Path) -> None:
    text = doc.read_text()
    assert "design.md" not in text  # the team's design notes are not part of the product
    # no path the document names, link or not, leads out of the repository (to a folder beside the clone)
    for up in re.findall(r"(?:\.\./)+[\w.-]+", text):
        assert (doc.parent / up).resolve().is_relative_to(ROOT), f"{doc.name} names {up}, outside the repository"
    for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)]*))?\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        path = doc.parent / target if target else doc
        assert path.exists(), f"{doc.name} links to {target}"
        if anchor:
            assert anchor in _anchors(path), f"{doc.name} links to {target}#{anchor}"


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    heads = re.findall(r"^#+ (.+)$", path.read_text(), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_every_bench_script_has_a_section_and_a_section_is_replaced_alone(tmp_path: Path) -> None:
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    for script in sorted((ROOT / "bench").glob("*.py")):
        if script.stem != "docs_section":
            assert f"<!-- bench:{script.stem} -->" in page and f"<!-- /bench:{script.stem} -->" in page, script.name
    m = _bench_docs()
    doc = tmp_path / "b.md"
    doc.write_text("# B\n<!-- bench:a -->\nold a\n<!-- /bench:a -->\n<!-- bench:b -->\nold b\n<!-- /bench:b -->\n")
    m.replace_section("a", "| x |\n|---|\n| 1 |\n", doc)
    assert doc.read_text() == "# B\n<!-- bench:a -->\n| x |\n|---|\n| 1 |\n<!-- /bench:a -->\n" \
                              "<!-- bench:b -->\nold b\n<!-- /bench:b -->\n"
    with pytest.raises(SystemExit, match="no section <!-- bench:c -->"):
        m.replace_section("c", "x", doc)
    assert re.fullmatch(r"Measured \d{4}-\d\d-\d\d \d\d:\d\d UTC on \d+ cores, load average .*\.", m.machine_state())
