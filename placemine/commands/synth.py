"""`placemine` subcommands of this package (filled in as the package lands)."""


def register(cli):
    pass
