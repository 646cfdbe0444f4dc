"""``python -m api.cli``: the ``omniplan`` command line."""

from api.cli import main

main()
