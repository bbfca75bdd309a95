"""A command-line server for the tests: it imports the CLI's heavy libraries once, then forks one fresh process per
``badwam-bench`` command (tests/conftest.py ``run_cli``).

Each command still runs in a process of its own, with its own arguments, folder, environment, exit code, stdout and
stderr, and its own interpreter teardown; only the 2-3 s of importing torch, MuJoCo and Meta-World is paid once per
test worker instead of once per command. Requests and replies are JSON lines on stdin and stdout; the first line out
names the top-level modules the server has imported, which a plugin folder added to PYTHONPATH must not shadow.
"""

import json
import os
import sys


def _child(request: dict) -> None:
    """In the forked process: become the command ``python -c '...main()' ARGS`` in ``cwd`` with ``env``, then exit."""
    import atexit
    import traceback

    import __main__

    for name in ("__file__", "__cached__"):  # a spawn pool must not re-run this file in its workers, as under -c
        __main__.__dict__.pop(name, None)
    __main__.__spec__ = None
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    # sys.path as ``python -c`` builds it: the current folder first, then the folders PYTHONPATH adds to the server's
    sys.path[0:1] = ["", *request.get("added_path", [])]
    stdin = os.open(os.devnull, os.O_RDONLY)
    out = os.open(request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    err = os.open(request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    for fd, target in ((stdin, 0), (out, 1), (err, 2)):
        os.dup2(fd, target)
        os.close(fd)
    sys.stdin = open(0, closefd=False)
    sys.stdout = open(1, "w", closefd=False)
    sys.stderr = open(2, "w", closefd=False)
    sys.argv = ["-c", *request["args"]]
    code = 0
    try:
        if request.get("preamble"):  # what ``python -c 'PREAMBLE...main()'`` runs first (conftest.killed_after)
            exec(compile(request["preamble"], "<string>", "exec"), __main__.__dict__)
        from badwam_bench.cli.commands import main

        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int) and exc.code is not None:
            print(exc.code, file=sys.stderr)
    except BaseException:  # what an uncaught exception does to a real process: a traceback and exit status 1
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def serve() -> None:
    """Answer each request line with the child's pid, then with its exit status once it ends."""
    import badwam_bench.cli.commands  # noqa: F401  (the imports every command pays)
    import badwam_bench.running.execution  # noqa: F401
    import badwam_bench.running.plan  # noqa: F401
    import badwam_bench.results.report  # noqa: F401
    import badwam_bench.sim.envs  # noqa: F401
    # imported lazily by most runs: stealth's SciPy stats (0.5 s a command), the ROC metrics (0.8 s), the renderer's GL
    import OpenGL.GL  # noqa: F401
    import skimage.metrics  # noqa: F401
    import sklearn.metrics  # noqa: F401

    reply = os.fdopen(os.dup(1), "w")
    reply.write(json.dumps({"modules": sorted({name.split(".")[0] for name in sys.modules})}) + "\n")
    reply.flush()
    for line in sys.stdin:
        request = json.loads(line)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            _child(request)
        reply.write(json.dumps({"pid": pid}) + "\n")
        reply.flush()
        _, status = os.waitpid(pid, 0)
        reply.write(json.dumps({"status": os.waitstatus_to_exitcode(status)}) + "\n")
        reply.flush()


if __name__ == "__main__":
    serve()
