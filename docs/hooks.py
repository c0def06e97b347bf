"""MkDocs hook: the built site shows the figures committed under `experiments/results/`.

The pages link to those figures as `../experiments/results/...`, a path that also resolves when
the Markdown is read in the repository. MkDocs only serves files under `docs/`, so this hook adds
the figures to the site under `experiments/results/` and points the links there.
"""

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
FOLDER = "experiments/results"


def on_files(files, config):
    """Adds every PNG under `experiments/results/` to the site, at the same relative path."""
    for path in sorted((ROOT / FOLDER).rglob("*.png")):
        files.append(
            File(
                path.relative_to(ROOT).as_posix(),
                src_dir=str(ROOT),
                dest_dir=config["site_dir"],
                use_directory_urls=config["use_directory_urls"],
            )
        )
    return files


def on_page_markdown(markdown, page, config, files):
    """Rewrites a page's links into `experiments/results/` from the repository's layout to the site's."""
    depth = page.file.src_uri.count("/")
    return markdown.replace(f"]({'../' * (depth + 1)}{FOLDER}/", f"]({'../' * depth}{FOLDER}/")
