"""docs/equations.md and docs/errata.md against the code: the map is current, every implemented
equation is tagged where it is implemented, every test it names exists, and every `errata N`
the code cites is an item of docs/errata.md."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

import paper_map  # noqa: E402


def test_equations_doc_is_current():
    doc = paper_map.DOC.read_text()
    assert paper_map.render(doc) == doc, "run: python tools/paper_map.py --write"


def test_every_equation_of_the_paper_is_mapped():
    assert sorted(paper_map.EQUATIONS) == list(range(1, 24))


def test_every_implemented_equation_is_tagged_in_the_code():
    tags = paper_map.tags()
    untagged = [
        n for n, (_, status, _, _) in paper_map.EQUATIONS.items()
        if status == "implemented" and not tags.get(n)
    ]  # fmt: skip
    assert not untagged, f"implemented but no `eq. (N)` tag at the code: {untagged}"
    assert {s for _, s, _, _ in paper_map.EQUATIONS.values()} <= {"implemented", "analysis"}


def test_every_named_test_exists():
    missing = []
    for n, (_, _, tests, _) in paper_map.EQUATIONS.items():
        assert tests, f"eq. ({n}) names no test"
        for t in tests:
            path, name = t.split("::")
            src = (ROOT / path).read_text()
            if not re.search(rf"^def {re.escape(name)}\(", src, re.M):
                missing.append(t)
    assert not missing, f"tests named in tools/paper_map.py that do not exist: {missing}"


def test_tags_are_parsed_with_lists_and_ranges():
    nums = paper_map._numbers
    assert nums("(5)") == [5]
    assert nums("(5), (14)") == [5, 14]
    assert nums("(19)-(23)") == [19, 20, 21, 22, 23]
    assert nums("(6)-(8), (12)") == [6, 7, 8, 12]


def test_cited_errata_exist():
    doc = (ROOT / "docs" / "errata.md").read_text()
    items = {int(m) for m in re.findall(r"^\| (\d+) \|", doc, re.M)}
    assert items == set(range(1, 10))
    cited = set()
    for pkg in ("hexftc", "sitl", "tests", "tools"):
        for path in (ROOT / pkg).rglob("*.py"):
            cited |= {int(x) for x in re.findall(r"\berrata[ _]?(\d+)", path.read_text())}
    assert cited and cited <= items, f"cited errata without an item: {sorted(cited - items)}"
    assert not [
        p for pkg in ("hexftc", "sitl") for p in (ROOT / pkg).rglob("*.py")
        if "ERRATA" in p.read_text()
    ], "cite errata as `errata N` (docs/errata.md)"  # fmt: skip
