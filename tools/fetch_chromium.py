"""Install the headless Chromium that checks ``palpate report``'s page into ``.venv/chromium/``.

The browser comes from the npm registry: the package ``@sparticuz/chromium``
ships a headless Chromium build for Linux x86-64 as brotli-compressed files
(``bin/chromium.br`` the executable, ``bin/al2023.tar.br`` the shared
libraries it needs, ``bin/swiftshader.tar.br`` the software GL, and
``bin/fonts.tar.br`` one font family).  This script downloads the pinned
tarball with the standard library, checks its SHA-256, decompresses the
files with the ``brotli`` package (the ``test`` extra) and lays them out as::

    .venv/chromium/
        chromium              the executable
        lib/lib/*.so*         the libraries of al2023.tar
        lib/*.so, *.json      swiftshader
        fonts/, fonts.conf    the fonts and a fontconfig file pointing at them
        INSTALLED             the version and the tarball's SHA-256 (written last)

Run it with ``LD_LIBRARY_PATH=<dir>/lib/lib:<dir>/lib`` and
``FONTCONFIG_FILE=<dir>/fonts.conf`` (``tests/chromium.py`` does).  It is
idempotent: with ``INSTALLED`` matching the pin it returns at once.  The
downloaded tarball is kept in ``~/.cache/palpate/`` (or
``$XDG_CACHE_HOME/palpate/``), so a new venv does not download it again.

Usage: ``python tools/fetch_chromium.py [DIR]`` (default ``.venv/chromium``
beside this repository's Makefile).  Exit 0 when installed (or, on a machine
other than Linux x86-64, which the build does not run on, with a line saying
nothing was installed), 1 with one line on stderr when it cannot be (no
network, a checksum mismatch, no brotli).
"""

from __future__ import annotations

import hashlib
import io
import os
import platform
import shutil
import sys
import tarfile
import tempfile
import urllib.request
from pathlib import Path

VERSION = "147.0.0"
URL = f"https://registry.npmjs.org/@sparticuz/chromium/-/chromium-{VERSION}.tgz"
#: SHA-256 of the tarball; the registry's own sha512 integrity of this version matched the same file
SHA256 = "18fe5404ce845594cd7d592fc07f37a19514079ba4d9c27192ad8b908743f16b"
#: about 68 MB; a download slower than this many seconds without a byte is abandoned
TIMEOUT_S = 60
CHUNK = 1 << 20

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DIR = ROOT / ".venv" / "chromium"
STAMP = "INSTALLED"

#: fontconfig file written beside the fonts (the package's own points at /tmp/fonts)
FONTS_CONF = """<?xml version="1.0"?>
<!DOCTYPE fontconfig SYSTEM "fonts.dtd">
<fontconfig>
  <dir>{fonts}</dir>
  <cachedir>{cache}</cachedir>
</fontconfig>
"""


def stamp_text() -> str:
    """What ``INSTALLED`` holds once the pinned version is unpacked."""
    return f"@sparticuz/chromium {VERSION} sha256 {SHA256}\n"


def installed(target: Path) -> bool:
    """Whether ``target`` holds the pinned version, completely unpacked."""
    try:
        return (target / STAMP).read_text() == stamp_text() and os.access(target / "chromium", os.X_OK)
    except OSError:
        return False


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "palpate"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def fetch_tarball() -> Path:
    """The pinned tarball in the cache (downloaded when missing or damaged); checksum checked."""
    cache = _cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    final = cache / f"sparticuz-chromium-{VERSION}.tgz"
    if final.is_file() and _sha256(final) == SHA256:
        return final
    print(f"fetch_chromium: downloading {URL} (about 68 MB)", file=sys.stderr)
    digest = hashlib.sha256()
    fd, partial = tempfile.mkstemp(prefix=final.name, suffix=".partial", dir=cache)
    try:
        with os.fdopen(fd, "wb") as out, urllib.request.urlopen(URL, timeout=TIMEOUT_S) as response:  # noqa: S310 - pinned https URL
            for chunk in iter(lambda: response.read(CHUNK), b""):
                digest.update(chunk)
                out.write(chunk)
        if digest.hexdigest() != SHA256:
            raise RuntimeError(f"{URL}: SHA-256 {digest.hexdigest()} is not the pinned {SHA256}")
        os.replace(partial, final)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)
    return final


def _unbrotli(data: io.BufferedReader, out_path: Path, brotli) -> None:
    """Decompress a brotli stream into ``out_path``, chunk by chunk (the executable is ~200 MB)."""
    decompressor = brotli.Decompressor()
    with open(out_path, "wb") as out:
        for chunk in iter(lambda: data.read(CHUNK), b""):
            out.write(decompressor.process(chunk))
        if not decompressor.is_finished():
            raise RuntimeError(f"{out_path.name}: truncated brotli stream")


def _untar(tar_path: Path, into: Path) -> None:
    into.mkdir(parents=True, exist_ok=True)
    with tarfile.open(tar_path) as tar:
        for member in tar.getmembers():  # refuse absolute paths, parent references and links out of the folder
            name = Path(member.name)
            if name.is_absolute() or ".." in name.parts or member.islnk() or member.issym() and (
                    Path(member.linkname).is_absolute() or ".." in Path(member.linkname).parts):
                raise RuntimeError(f"{tar_path.name}: unsafe member {member.name!r}")
        tar.extractall(into, filter="data") if hasattr(tarfile, "data_filter") else tar.extractall(into)


def unpack(tarball: Path, target: Path) -> None:
    """Lay the browser out in ``target`` (built beside it, then renamed into place)."""
    try:
        import brotli
    except ImportError:
        raise RuntimeError("the brotli package is missing: pip install -e '.[test]'") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent))
    staging.chmod(0o755)  # mkdtemp makes it private; the result is an ordinary folder
    try:
        with tarfile.open(tarball, "r:gz") as npm:
            for name in ("chromium", "al2023.tar", "swiftshader.tar", "fonts.tar"):
                member = npm.extractfile(f"package/bin/{name}.br")
                if member is None:
                    raise RuntimeError(f"{tarball.name}: package/bin/{name}.br is not a file")
                _unbrotli(member, staging / name, brotli)
        (staging / "chromium").chmod(0o755)
        _untar(staging / "al2023.tar", staging / "lib")
        _untar(staging / "swiftshader.tar", staging / "lib")
        _untar(staging / "fonts.tar", staging)
        for name in ("al2023.tar", "swiftshader.tar", "fonts.tar"):
            (staging / name).unlink()
        (staging / "fonts.conf").write_text(FONTS_CONF.format(fonts=target / "fonts", cache=target / "fonts-cache"))
        (staging / STAMP).write_text(stamp_text())
        if target.exists():
            shutil.rmtree(target)
        os.replace(staging, target)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def main(argv: list[str]) -> int:
    target = Path(argv[0]).absolute() if argv else DEFAULT_DIR
    if installed(target):
        return 0
    if sys.platform != "linux" or platform.machine().lower() not in ("x86_64", "amd64"):
        print(f"fetch_chromium: @sparticuz/chromium is built for Linux x86-64 only, not {sys.platform} "
              f"{platform.machine()}: nothing installed (the browser tests will be skipped)", file=sys.stderr)
        return 0
    try:
        unpack(fetch_tarball(), target)
    except (OSError, RuntimeError, tarfile.TarError) as exc:
        print(f"fetch_chromium: cannot install the headless Chromium into {target}: {exc}", file=sys.stderr)
        return 1
    print(f"fetch_chromium: @sparticuz/chromium {VERSION} installed in {target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
