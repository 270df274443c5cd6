"""The one place the version lives: the package, pyproject.toml (dynamic) and the
``generator`` field of every ``.srbf`` header read it from here."""

__version__ = "0.1.0"

#: what a ``.srbf`` header's ``generator`` field says
GENERATOR = f"srbf {__version__}"
