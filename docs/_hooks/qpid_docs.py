"""mkdocs hooks of the project's documentation (``hooks:`` in ``mkdocs.yml``).

Two directives, each a line of its own in a page's markdown, expanded before the
page is rendered:

``<!-- modules: PATH -->``
    one mkdocstrings ``:::`` block per public module found under the folder PATH
    (a repository path such as ``toolbox/sim``; recursive, in path order; add
    ``, flat`` for the folder's own modules only). The reference follows the
    tree: a module added, moved or renamed appears under its new name without an
    edit here, and a module is never listed twice or forgotten.
``<!-- notebook: PATH -->``
    the notebook at PATH (``.ipynb``) as markdown, read from the file without
    executing it: markdown cells as they are, code cells as Python blocks, text
    outputs stored in the file as text blocks.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

_DIRECTIVE = re.compile(r"^<!-- (modules|notebook): ([^,>]+?)(, flat)? -->$", re.M)


def _root(config) -> Path:
    return Path(config["config_file_path"]).resolve().parent


def _modules(root: Path, folder: str, flat: bool) -> list[str]:
    base = root / folder
    if not (base / "__init__.py").is_file():
        raise ValueError(f"docs: <!-- modules: {folder} --> names no package folder under {root}")
    files = sorted(base.glob("*.py") if flat else base.rglob("*.py"))
    names = []
    for f in files:
        rel = f.relative_to(root).with_suffix("")
        parts = list(rel.parts)
        if any(p.startswith("_") and p != "__init__" for p in parts) or parts[-1] == "__main__":
            continue
        if not all((root.joinpath(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))):
            continue            # a folder of scripts, not a package
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return sorted(set(names), key=lambda n: (n.split("."), n))


def _own_names(root: Path, name: str) -> list[str] | None:
    """The public names a package's ``__init__`` defines itself (None for a module): the
    names it imports from its modules are documented under those modules, once."""
    init = root.joinpath(*name.split(".")) / "__init__.py"
    if not init.is_file():
        return None
    own = []
    for node in ast.parse(init.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.append(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            own += [t.id for t in targets if isinstance(t, ast.Name)]
    return [n for n in own if not n.startswith("_")]


def _block(root: Path, name: str) -> str:
    own = _own_names(root, name)
    if own is None:
        return f"::: {name}"
    members = json.dumps(own) if own else "false"
    return f"::: {name}\n    options:\n      members: {members}"


def _api(root: Path, folder: str, flat: bool) -> str:
    return "\n\n".join(_block(root, name) for name in _modules(root, folder, flat))


def _notebook(root: Path, path: str) -> str:
    nb = json.loads((root / path).read_text(encoding="utf-8"))
    out = []
    for cell in nb["cells"]:
        src = "".join(cell["source"]).rstrip()
        if cell["cell_type"] == "markdown":
            # the notebook's own headings sit below the page's title
            out.append(re.sub(r"^(#+) ", r"#\1 ", src, flags=re.M))
        elif cell["cell_type"] == "code":
            out.append(f"```python\n{src}\n```")
            text = "".join("".join(o.get("text", "")) or "".join(o.get("data", {}).get("text/plain", ""))
                           for o in cell.get("outputs", []))
            if text.strip():
                out.append(f"```text\n{text.rstrip()}\n```")
    return "\n\n".join(out)


def on_page_markdown(markdown, page, config, files):
    root = _root(config)

    def expand(m):
        kind, path, flat = m.group(1), m.group(2).strip(), bool(m.group(3))
        return _api(root, path, flat) if kind == "modules" else _notebook(root, path)

    return _DIRECTIVE.sub(expand, markdown)
