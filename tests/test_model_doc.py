"""The model the code implements is documented in the repository (docs/model.md): every
section the code cites exists, and nothing names a file outside the repository."""

import re

from conftest import RANK_FREE, REPO

pytestmark = RANK_FREE

SOURCES = [*(REPO / "fenicsfiber").rglob("*.py"), *(REPO / "demos").glob("*"), *(REPO / "docs").rglob("*.md"),
           *(REPO / "docs").rglob("*.py"), *(REPO / "benchmarks").glob("*.py"), REPO / "README.md"]
SOURCES = [path for path in SOURCES if "_build" not in path.parts]


def test_every_cited_section_of_the_model_exists():
    headings = set(re.findall(r"^## (§\d+)", (REPO / "docs" / "model.md").read_text(), re.MULTILINE))
    assert headings == {f"§{n}" for n in range(1, 9)}
    cited = set()
    for path in SOURCES:
        if path.is_file():
            for group in re.findall(r"docs/model\.md ((?:§\d+(?:[-,] ?)?)+)", path.read_text(errors="ignore")):
                cited.update(f"§{n}" for n in re.findall(r"\d+", group))
    assert cited and cited <= headings, cited - headings


def test_nothing_names_a_path_outside_the_repository():
    outside = [str(path.relative_to(REPO)) for path in SOURCES
               if path.is_file() and re.search(r"shared/reference|\.\./shared", path.read_text(errors="ignore"))]
    assert outside == []
