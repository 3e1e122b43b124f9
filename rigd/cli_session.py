"""Placeholder until the cli_session commands land (this session)."""


def register(sub) -> None:
    return None
