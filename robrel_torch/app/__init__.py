"""The ``robrel`` command: :mod:`~robrel_torch.app.cli` (parser, ``main``, errors and exit codes) and one
module per subcommand (``audit_command``, ``validate_command``, ``plot_command``), each exposing
``add_parser(subparsers) -> None`` and ``run(args) -> int``."""
