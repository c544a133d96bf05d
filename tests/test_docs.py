"""The docs describe the current system: no work-period word anywhere, bounded page lengths, and
every relative link, anchor, repository path and section title the pages name exists."""
import re
import subprocess
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
WORD = "sess" + "ion"  # spelled so that this file passes its own check
ALLOWED = ("start_new_" + WORD, 'scope="' + WORD + '"')
SKIPPED = {"docs/monte_carlo/results.csv"}
PAGES = ["README.md", "config/README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
# where a named path may start: the root, a package folder, or a package itself
PACKAGES = (ROOT, ROOT / "ppc_formation_ros", ROOT / "ppc_formation_ros" / "ppc_formation_ros",
            ROOT / "ppc_formation_msgs_py", ROOT / "ppc_formation_msgs_py" / "ppc_formation_msgs_py")
TOP = ("scripts", "tests", "docs", "config", "core", "nodes", "launcher", "bag", "analysis", "runtime", "study",
       "tools", "cli", "ppc_formation_ros", "ppc_formation_msgs_py")
PATH = re.compile(r"(?<![\w./<>-])((?:%s)/[\w./-]*\.(?:py|md|yaml|json|rviz|xml|csv|jsonl|gif|png|txt))" % "|".join(TOP))
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def tracked_text_files() -> dict[str, str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = {}
    for name in out.decode().split("\0"):
        path = ROOT / name
        if not name or name in SKIPPED or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            files[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return files


def test_no_work_period_word_in_any_tracked_text_file():
    hits = []
    for name, text in tracked_text_files().items():
        for lineno, line in enumerate(text.splitlines(), 1):
            for allowed in ALLOWED:
                line = line.replace(allowed, "")
            if WORD in line.lower():
                hits.append(f"{name}:{lineno}: {line.strip()[:100]}")
    assert not hits, f"{len(hits)} lines name the work period:\n" + "\n".join(hits)


@pytest.mark.parametrize("page,limit", [("README.md", 320), ("docs/performance.md", 270)])
def test_the_page_stays_short(page, limit):
    lines = len((ROOT / page).read_text().splitlines())
    assert lines <= limit, f"{page} has {lines} lines, more than {limit}"


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower()
    text = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LN")
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, flags=re.M)}


def test_the_slug_is_githubs():
    assert slug("A node's teardown hangs") == "a-nodes-teardown-hangs"
    assert slug("summary.json") == "summaryjson"
    assert slug("Wire: raw CDR on the control topics") == "wire-raw-cdr-on-the-control-topics"
    assert slug("The `continuous` method (the paper's ground truth)") == "the-continuous-method-the-papers-ground-truth"


@pytest.mark.parametrize("page", PAGES)
def test_every_relative_link_and_anchor_resolves(page):
    source = ROOT / page
    text = re.sub(r"```.*?```", "", source.read_text(), flags=re.S)
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (source.parent / file).resolve() if file else source
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading with that anchor")
    assert not broken, f"{page}:\n" + "\n".join(broken)


@pytest.mark.parametrize("page", PAGES)
def test_every_repository_path_a_page_names_exists(page):
    text = (ROOT / page).read_text()
    missing = sorted({p for p in PATH.findall(text)
                      if not any((base / p.rstrip(".")).exists() for base in PACKAGES)})
    assert not missing, f"{page} names paths that are not in the repository: {missing}"


SECTION = re.compile(r'((?:docs/)?[\w]+\.md) "([^"]+)"')


def sections(page: Path) -> list[str]:
    """The headings and bold run-in titles of a page, without Markdown's backticks."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    names = re.findall(r"^#+\s+(.*)$", text, flags=re.M) + re.findall(r"\*\*(.+?)\*\*", text)
    return [name.replace("`", "").strip() for name in names]


@pytest.mark.parametrize("page", PAGES)
def test_every_section_a_page_names_by_title_exists(page):
    source = ROOT / page
    text = " ".join(source.read_text().split())  # a title may wrap across lines
    missing = []
    for file, title in SECTION.findall(text):
        dest = next((d for d in (ROOT / file, source.parent / file) if d.exists()), None)
        title = title.replace("`", "")
        if dest is None or not any(name.startswith(title) for name in sections(dest)):
            missing.append(f'{file} "{title}"')
    assert not missing, f"{page} names sections that do not exist: {missing}"
