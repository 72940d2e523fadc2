"""Regenerate ``mavftc.py`` from ``mavftc.xml`` with pymavlink's mavgen.

``python -m companion.mavlink.dialect.generate [--output PATH]``. The include of common.xml is resolved
against the pymavlink installation, so the result depends on the pinned pymavlink version; the
test ``tests/unit/test_dialect.py`` regenerates and compares byte for byte.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
XML = HERE / "mavftc.xml"
MODULE = HERE / "mavftc.py"


def generate(output: Path) -> None:
    import pymavlink
    from pymavlink.generator import mavgen

    defs = Path(pymavlink.__file__).parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copy(defs / name, tmpdir / name)
        xml = tmpdir / XML.name
        shutil.copy(XML, xml)
        opts = mavgen.Opts(str(output), wire_protocol="2.0", language="Python3", validate=True,
                           strict_units=False)
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok:
            raise RuntimeError(f"mavgen failed on {XML}:\n{chatter.getvalue()}")
    # mavgen records the XML path it read; make the output independent of the temp dir.
    text = output.read_text().replace(str(tmpdir) + "/", "")
    output.write_text(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--output", type=Path, default=MODULE)
    args = ap.parse_args()
    generate(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
