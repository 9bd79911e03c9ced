"""Token buckets per client in a bounded table: the dashboard's and the station's command and auth-failure rate limits."""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass

MAX_CLIENTS = 4096     # clients one limiter remembers; the least recently seen is forgotten first (counted)


@dataclass
class _Bucket:
    tokens: float
    t: float


class RateLimiter:
    """`rate` tokens a second per client, at most `burst` saved up; `take(client)` spends one if there is one.

    A forgotten client starts again with a full bucket, so the table's bound (`max_clients`) is a memory bound,
    not a loophole for one client: it would need `max_clients` other addresses to be forgotten.
    """

    def __init__(self, rate: float, burst: int, *, max_clients: int = MAX_CLIENTS, clock=time.monotonic) -> None:
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a finite number > 0 per second, got {rate!r}")
        if not (isinstance(burst, int) and burst >= 1):
            raise ValueError(f"burst must be a whole number >= 1, got {burst!r}")
        self.rate, self.burst, self.max_clients = float(rate), burst, max_clients
        self._clock = clock
        self._buckets: collections.OrderedDict[str, _Bucket] = collections.OrderedDict()
        self.limited = 0       # requests refused, since start
        self.forgotten = 0     # clients dropped from the table to keep it bounded

    def _bucket(self, client: str) -> _Bucket:
        now = self._clock()
        b = self._buckets.get(client)
        if b is None:
            b = self._buckets[client] = _Bucket(float(self.burst), now)
            while len(self._buckets) > self.max_clients:
                self._buckets.popitem(last=False)
                self.forgotten += 1
        else:
            b.tokens = min(float(self.burst), b.tokens + (now - b.t) * self.rate)
            b.t = now
            self._buckets.move_to_end(client)
        return b

    def allowed(self, client: str) -> bool:
        """Whether `client` has a token left, without spending it."""
        ok = self._bucket(client).tokens >= 1.0
        if not ok:
            self.limited += 1
        return ok

    def take(self, client: str) -> bool:
        """Spend one of `client`'s tokens; False (and counted) when it has none left."""
        b = self._bucket(client)
        if b.tokens < 1.0:
            self.limited += 1
            return False
        b.tokens -= 1.0
        return True

    def retry_after(self, client: str) -> int:
        """Whole seconds until `client` has a token again (for the Retry-After header)."""
        b = self._bucket(client)
        return max(1, math.ceil((1.0 - b.tokens) / self.rate))
