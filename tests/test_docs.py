"""The docs' links resolve: every in-page anchor names a heading of its page, and every
relative link names a file or folder of the checkout."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "docs/RESULTS.md", "docs/PERFORMANCE.md", "results/README.md"]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped but '-' and '_',
    spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_slug_matches_github_rules():
    assert slug("Figure 3 at 2.5M frames (GPU, `make fig3 FIG3_SCALE=gpu-2.5m`)") == (
        "figure-3-at-25m-frames-gpu-make-fig3-fig3_scalegpu-25m"
    )
    assert slug("lambda_Q = 0") == "lambda_q--0"


def links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # not in code blocks
    return LINK.findall(text)


@pytest.mark.parametrize("doc", DOCS)
def test_links_resolve(doc):
    path = ROOT / doc
    headings = {slug(m) for m in re.findall(r"^#+ (.*)$", path.read_text(), flags=re.M)}
    bad = []
    for target in links(path):
        if re.match(r"[a-z]+:", target):  # http(s), mailto: not checked here
            continue
        file, _, anchor = target.partition("#")
        if file:
            if not (path.parent / file).exists():
                bad.append(target)
        elif anchor not in headings:
            bad.append(target)
    assert not bad, f"{doc}: links that resolve to nothing: {bad}"
