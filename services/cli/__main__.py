"""``python -m services.cli``: the ``sensorimotor`` command."""

from services.cli.app import main

if __name__ == "__main__":
    raise SystemExit(main())
