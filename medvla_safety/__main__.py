"""``python -m medvla_safety``: the ``medvla-safety`` command, without its script."""

from medvla_safety.outputs.cli import main

if __name__ == "__main__":
    main()
