"""Placeholder until rigctl doctor lands (this session)."""


def register(sub) -> None:
    return None
