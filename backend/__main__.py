import os
import sys

from backend.cli import main

code = main()
if code > 128:
    # Stopped by a signal, everything already cleaned up: skip the interpreter's teardown, which an extension
    # module interrupted while it was being imported (Open3D) can turn into exit status 1.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
raise SystemExit(code)
