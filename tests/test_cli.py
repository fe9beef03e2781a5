"""The dispatcher: a bad option (UserError) or bad input a library layer refused (InputError)
is one line on stderr and exit code 2."""

from __future__ import annotations

import pytest

from mrest import cli
from mrest.errors import ConfigError, UserError


@pytest.mark.parametrize("error", [UserError("--x must be >= 1"), ConfigError("--x must be >= 1")])
def test_user_and_library_errors_print_one_line_and_exit_2(monkeypatch, capsys, error):
    def fail(args):
        raise error

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser.set_defaults(func=fail, command="data")
    assert cli.main([]) == 2
    assert capsys.readouterr().err == "mrest data: error: --x must be >= 1\n"
