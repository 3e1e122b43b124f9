"""Placeholder until the cli_profile commands land (this session)."""


def register(sub) -> None:
    return None
