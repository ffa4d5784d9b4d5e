"""``Registry``: named registrations of one kind, in the order they were made. The algorithms
(``apaa_jax.agents.register``) and the tasks (``apaa_jax.envs.register_env``) are each one."""

from __future__ import annotations

from typing import Generic, Iterator, TypeVar

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """``key`` is the config key the names are given to (``algo``, ``env``), ``noun`` what one is
    called in an error (``algorithm``), ``remover`` the function that undoes a registration."""

    def __init__(self, key: str, noun: str, remover: str):
        self.key, self.noun, self.remover = key, noun, remover
        self._entries: dict[str, T] = {}

    def add(self, name: str, entry: T) -> T:
        """Register ``entry`` as ``name``; ValueError if the name is taken."""
        if name in self._entries:
            raise ValueError(f"{self.key}: {name!r} is registered already; {self.remover} it first")
        self._entries[name] = entry
        return entry

    def remove(self, name: str) -> T:
        """Take ``name`` out; returns its registration (ValueError as ``get`` if there is none)."""
        self.get(name)
        return self._entries.pop(name)

    def get(self, name: str) -> T:
        """The registration of ``name``; ValueError naming the registered ones if there is none."""
        try:
            return self._entries[name]
        except KeyError:
            raise ValueError(f"{self.key}: unknown {self.noun} {name!r}; allowed: {', '.join(self._entries)}") from None

    def names(self) -> tuple[str, ...]:
        """The registered names, in the order they were registered."""
        return tuple(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[T]:
        return iter(self._entries.values())
