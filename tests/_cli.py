"""The command line run in-process, for the tests of `jaxnav.cli`."""

from __future__ import annotations

from jaxnav.cli import _main as cli


def run(argv, capsys):
    """`jaxnav ARGV` in-process, through `jaxnav.cli.main`.

    Args:
        argv: the arguments after `jaxnav`; each is passed through `str`, so paths and
            numbers may be given as they are.
        capsys: pytest's `capsys` fixture; its captured output is read (and so cleared).

    Returns:
        `(code, out, err)`: the exit status (from the return value or a `SystemExit`),
        and the standard output and error captured since the last read.
    """
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, match: str = ""):
    """The command refused its input: exit status 2 and one `jaxnav: error:` line containing `match` (any case)."""
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxnav: error: "), err
    assert "Traceback" not in err
    assert match.lower() in lines[0].lower(), lines[0]
