"""The README and docs/architecture.md are self-contained and name files that exist."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ARCH = ROOT / "docs" / "architecture.md"


def test_readme_links_only_to_files_in_the_repository():
    text = (ROOT / "README.md").read_text()
    assert "../shared" not in text
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert "docs/architecture.md" in links
    for link in links:
        if not link.startswith(("http://", "https://")):
            assert (ROOT / link).exists(), link


def test_architecture_paths_exist():
    text = ARCH.read_text()
    # Paths (a folder and something in it); bare folder names are the table's (below).
    paths = set(re.findall(r"`([\w.-]+/[\w./-]+)`", text))
    assert "cosim/commands/common.py" in paths
    for p in paths:
        assert (ROOT / p).exists(), p
    # The data-flow diagram's files, relative to cosim/.
    diagram = text.split("```")[1]
    for p in re.findall(r"([\w/]+\.py)", diagram):
        assert (ROOT / "cosim" / p).exists() or (ROOT / p).exists(), p


def test_architecture_folder_table_names_existing_files():
    rows = re.findall(r"^\| `([\w/]+/)`[^|]* \| (.+) \|$", ARCH.read_text(), flags=re.M)
    assert len(rows) >= 6
    for folder, what in rows:
        for name in re.findall(r"`([\w]+\.(?:py|c|h)|[\w]+/)`", what):
            assert (ROOT / folder / name).exists() or (ROOT / name).exists(), folder + name
