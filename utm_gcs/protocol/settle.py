"""A refusal that stands only after it has settled: shared by the GCS machines that wait for an ack.

A link that duplicates datagrams can carry a command, or an upload's last mission item, twice; the
vehicle executes the first copy and refuses the second, and the two answers may arrive in either
order. So a refusal is the answer only ``settle_s`` after it came: an acceptance meanwhile wins; at
the caller's own deadline (:meth:`Settling.settle_now`) the refusal stands at once. ``settle_s=0``
lets it stand as it comes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["Settling"]


class Settling:
    """Mixed into a machine with ``settle_s``, ``finished``, ``_deadline`` and ``_fail(error)``."""

    settle_s: float
    _deadline: float | None
    _refusal: Any = None  # the refusal settling (an instance attribute once one came)

    if TYPE_CHECKING:  # the host machine's (declared only here, so that nothing of it is shadowed)
        @property
        def finished(self) -> bool: ...

        def _fail(self, error: Any) -> None: ...

    @property
    def settling(self) -> bool:
        """A refusal has come and waits out ``settle_s``."""
        return self._refusal is not None and not self.finished

    def settle_now(self) -> None:
        """Let a settling refusal stand at once (the caller's own deadline has come)."""
        if self.settling:
            self._fail(self._refusal)

    def _refuse(self, refusal: Any, now: float) -> None:
        """A refusal came: it settles (a later one changes nothing), or stands at once with settle_s 0."""
        if self.settle_s <= 0:
            self._fail(refusal)
        elif self._refusal is None:
            self._refusal, self._deadline = refusal, now + self.settle_s

    def _settled(self, now: float) -> bool:
        """For handle_timeout: True if a settling refusal's time has come (it then stands)."""
        if self.settling and self._deadline is not None and now >= self._deadline:
            self.settle_now()
            return True
        return False
