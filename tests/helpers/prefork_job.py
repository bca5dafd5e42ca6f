"""A job for the prefork server's tests (``--entry tests.helpers.prefork_job:main``): what a child sees of
its process, how it exits, and a job that runs until it is killed."""

import json
import os
import sys
import time


def main(argv: list[str]) -> None:
    what, *rest = argv
    if what == "show":
        print(json.dumps({"cwd": os.getcwd(), "probe": os.environ.get("PREFORK_PROBE"), "stdin": sys.stdin.read(),
                          "argv": argv, "pid": os.getpid(), "ppid": os.getppid(), "pgid": os.getpgid(0),
                          "imported": os.environ.get("PREFORK_IMPORTED"), "sys_argv": sys.argv}))
        sys.stderr.write("a line on stderr\n")
    elif what == "exit":
        sys.exit(int(rest[0]))
    elif what == "raise":
        raise RuntimeError("a failing job")
    elif what == "wait":  # its pid into a file, then until it is killed
        with open(rest[0] + ".tmp", "w") as f:
            f.write(str(os.getpid()))
        os.replace(rest[0] + ".tmp", rest[0])
        while True:
            time.sleep(0.05)
