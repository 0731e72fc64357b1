"""``python -m sitl`` is not the SITL's command line: the vehicles come from a
scenario, which only ``mecflight`` reads (``sitl`` never imports ``planner``)."""

import sys

if __name__ == "__main__":
    sys.stderr.write("sitl: run the built-in SITL with `mecflight sitl` (see `mecflight sitl --help`)\n")
    sys.exit(2)
