"""formation_lib never imports the middleware (zenoh) or the wire codec (msgpack)."""

import subprocess
import sys


def test_formation_lib_does_not_import_zenoh_or_msgpack() -> None:
    code = (
        "import sys, formation_lib\n"
        "bad = [m for m in ('zenoh', 'msgpack') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"formation_lib imported {out.stdout.strip()}"
