"""Fill Solara's asset cache so that the dashboard renders on a machine without internet.

A Solara page loads its JavaScript, CSS and fonts through the server's CDN proxy
(``/_solara/cdn/<package>@<version>/<file>``). The proxy answers from a cache folder,
``<sys.prefix>/share/solara/cdn/`` (setting ``SOLARA_ASSETS_PROXY_CACHE_DIR``), and downloads a
missing file from a public CDN the first time. Without internet a missing file leaves the page
blank ("Loading resources") or without its styles.

The ``solara-assets`` package, of the same version as ``solara``, fills most of the cache.
What it may lack are a few npm packages: :data:`PACKAGES` lists each with the files the page
requests from it. This module checks them and fetches the missing ones from the npm registry
with ``npm pack`` (each tarball's ``package/`` folder becomes ``<cache>/<name>@<version>/``).
A machine with internet needs none of this.

Usage::

    python -m dashboard.offline_assets            # check, and fetch what is missing
    python -m dashboard.offline_assets --check    # only check (exit 1 when incomplete)
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

__all__ = ["PACKAGES", "cache_dir", "missing", "fill", "main"]

#: npm packages (``name@version``) the page loads through the CDN proxy, with files of each
#: that must be in the cache (found by recording a page load in a browser).
PACKAGES = {
    "font-awesome@4.5.0": ("css/font-awesome.min.css", "fonts/fontawesome-webfont.woff2"),
    "requirejs@2.3.6": ("require.js",),
    "katex@0.16.9": ("dist/katex.min.css", "dist/katex.min.js",
                     "dist/contrib/auto-render.min.js"),
    # Solara's Vega-Lite widget (the page's plots, and Mesa's Altair plots) asks for major
    # versions: the CDN serves the newest of each, and so does ``npm pack``.
    "vega@5": ("build/vega.min.js",),
    "vega-lite@5": ("build/vega-lite.min.js",),
    "vega-embed@6": ("build/vega-embed.min.js",),
}

#: What solara-assets provides, checked too (a solara-assets of another version than solara
#: ships other versions of these).
SOLARA_ASSETS_FILES = ("@widgetti/solara-vuetify-app@10.1.1/dist/main8.css",)


def cache_dir() -> Path:
    """The proxy's cache folder, as the Solara server will use it."""
    env = os.environ.get("SOLARA_ASSETS_PROXY_CACHE_DIR")
    if env:
        return Path(env)
    return Path(sys.prefix) / "share" / "solara" / "cdn"


def versions() -> dict:
    """Installed versions of solara and solara-assets (None when not installed)."""
    out = {}
    for name in ("solara", "solara-assets"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def missing(cache: Path | None = None) -> list[str]:
    """The entries of :data:`PACKAGES` whose files are not all in the cache."""
    cache = cache_dir() if cache is None else cache
    return [pkg for pkg, files in PACKAGES.items()
            if not all((cache / pkg / f).is_file() for f in files)]


def problems(cache: Path | None = None) -> list[str]:
    """Everything that would keep the page from rendering offline, in words ([] if none)."""
    cache = cache_dir() if cache is None else cache
    out = []
    v = versions()
    if v["solara"] is None:
        out.append("solara is not installed (pip install -e \".[viz]\")")
    if v["solara-assets"] is None:
        out.append("solara-assets is not installed (it is in the viz extra)")
    elif v["solara"] is not None and v["solara-assets"] != v["solara"]:
        out.append(f"solara-assets {v['solara-assets']} does not match solara {v['solara']}")
    out += [f"{f} is not in {cache}" for f in SOLARA_ASSETS_FILES if not (cache / f).is_file()]
    out += [f"{pkg} is not in {cache}" for pkg in missing(cache)]
    return out


def fill(cache: Path | None = None, npm: str = "npm") -> list[str]:
    """Fetch each missing package of :data:`PACKAGES` with ``npm pack`` into the cache.

    Returns the packages fetched. Raises ``RuntimeError`` when npm is missing or fails.
    """
    cache = cache_dir() if cache is None else cache
    todo = missing(cache)
    if not todo:
        return []
    exe = shutil.which(npm)
    if exe is None:
        raise RuntimeError(f"offline assets: npm is needed to fetch {', '.join(todo)}")
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run([exe, "pack", "--json", *todo], cwd=tmp, capture_output=True,
                              text=True, timeout=600)
        if done.returncode != 0:
            raise RuntimeError(f"offline assets: npm pack failed: {done.stderr.strip()}")
        packed = json.loads(done.stdout)
        if len(packed) != len(todo):
            raise RuntimeError(f"offline assets: npm pack gave {len(packed)} tarballs for "
                               f"{len(todo)} packages")
        for pkg, info in zip(todo, packed):
            tarball = Path(tmp) / info["filename"]
            unpacked = Path(tmp) / ("unpacked-" + info["filename"])
            with tarfile.open(tarball) as tar:
                tar.extractall(unpacked, filter="data")
            target = cache / pkg
            if target.exists():
                shutil.rmtree(target)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(unpacked / "package"), str(target))
    still = missing(cache)
    if still:
        raise RuntimeError(f"offline assets: still missing after npm pack: {', '.join(still)}")
    return todo


def main(argv: list[str] | None = None) -> int:
    """Check the cache and fill it; exit 0 when complete, 1 otherwise."""
    parser = argparse.ArgumentParser(prog="python -m dashboard.offline_assets",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only check, fetch nothing")
    args = parser.parse_args(argv)
    cache = cache_dir()
    if not args.check:
        try:
            fetched = fill(cache)
        except RuntimeError as exc:
            print(exc, file=sys.stderr)
            return 1
        for pkg in fetched:
            print(f"offline assets: fetched {pkg} into {cache}")
    found = problems(cache)
    for p in found:
        print(f"offline assets: {p}", file=sys.stderr)
    if not found:
        print(f"offline assets: complete in {cache}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
