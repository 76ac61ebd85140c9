"""Named layouts of the flat vectors the closed loop carries.

Every vector of the loop (the parameter vector ``P``, the loop state ``z``, the controller state
``c``, the log ``w``) is a concatenation of what its components declare. A :class:`Layout` is the
ordered tuple of those names; code reads entries and groups of entries by name and prefix, never by
a literal index::

    P = Layout(["plant.g", "plant.K_pp", ..., "pid.kp_pitch", ...])
    P.get(vec, "pid.kp_pitch")            # one entry (SX, MX, DM or numpy)
    P.sub(vec, ["sim.ref_pitch", "sim.ref_yaw"])  # several, stacked
    z.slice("c.")                          # the contiguous block of names starting with "c."
    z.part(vec, "c.")                      # that block of a vector

A name of the form ``prefix.rest`` belongs to the block ``prefix.``; :meth:`Layout.concat` joins
layouts under prefixes so that each block is contiguous by construction.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import casadi as ca
import numpy as np

__all__ = ["Layout", "AXIS_SUFFIXES", "PARAM_SUFFIXES", "axis_names"]

#: Suffixes of per-axis signals and states (pitch angle theta, yaw angle psi).
AXIS_SUFFIXES = ("_theta", "_psi")
#: Suffixes of per-axis parameters (the keys users type: ``pid.kp_pitch``).
PARAM_SUFFIXES = ("_pitch", "_yaw")


def axis_names(stem: str, suffixes=AXIS_SUFFIXES) -> tuple[str, str]:
    """``(stem_theta, stem_psi)`` (or with the given suffixes)."""
    return tuple(stem + s for s in suffixes)


class Layout:
    """An ordered tuple of unique names: the meaning of each entry of a flat vector.

    Parameters
    ----------
    names : iterable of str
        Entry names, unique.
    """

    __slots__ = ("names", "_index")

    def __init__(self, names: Iterable[str]):
        self.names = tuple(names)
        self._index = {n: i for i, n in enumerate(self.names)}
        if len(self._index) != len(self.names):
            seen, dup = set(), []
            for n in self.names:
                if n in seen:
                    dup.append(n)
                seen.add(n)
            raise ValueError(f"layout names repeat: {', '.join(sorted(set(dup)))}")

    # ----------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __contains__(self, name) -> bool:
        return name in self._index

    def __eq__(self, other) -> bool:
        return isinstance(other, Layout) and other.names == self.names

    def __hash__(self) -> int:
        return hash(self.names)

    def __repr__(self) -> str:
        return f"Layout({len(self.names)} entries)"

    def index(self, name: str) -> int:
        """Position of ``name``; a KeyError lists the valid names."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no entry {name!r} in this layout; entries: {', '.join(self.names)}") from None

    def get(self, vec, name: str):
        """The entry ``name`` of ``vec`` (any indexable vector laid out as this layout)."""
        return vec[self.index(name)]

    def sub(self, vec, names: Iterable[str]):
        """The entries ``names`` of ``vec``, stacked (``ca.vertcat`` for CasADi, an array for numpy)."""
        idx = [self.index(n) for n in names]
        if isinstance(vec, (ca.SX, ca.MX, ca.DM)):
            return ca.vertcat(*[vec[i] for i in idx])
        return np.asarray(vec)[idx]

    def slice(self, prefix: str) -> slice:
        """The contiguous block of names that start with ``prefix`` (an error if not contiguous)."""
        idx = [i for i, n in enumerate(self.names) if n.startswith(prefix)]
        if not idx:
            return slice(0, 0)
        if idx[-1] - idx[0] + 1 != len(idx):
            raise ValueError(f"the names starting with {prefix!r} are not contiguous")
        return slice(idx[0], idx[-1] + 1)

    def part(self, vec, prefix: str):
        """The block ``prefix`` of ``vec``."""
        return vec[self.slice(prefix)]

    def names_with(self, prefix: str, strip: bool = True) -> tuple[str, ...]:
        """The names of the block ``prefix`` (without the prefix when ``strip``)."""
        out = [n for n in self.names if n.startswith(prefix)]
        return tuple(n[len(prefix):] for n in out) if strip else tuple(out)

    def pack(self, values: Mapping[str, float]) -> np.ndarray:
        """A numpy vector from ``{name: value}``; every name must be given."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise KeyError(f"no value for {', '.join(missing)}")
        return np.array([float(values[n]) for n in self.names], dtype=float)

    def unpack(self, vec) -> dict:
        """``{name: value}`` of a numeric vector."""
        v = np.asarray(vec, dtype=float).ravel()
        if v.size != len(self.names):
            raise ValueError(f"vector has {v.size} entries, layout {len(self.names)}")
        return dict(zip(self.names, v.tolist()))

    def assemble(self, parts: Mapping):
        """The SX vector of this layout from ``parts``: ``{name: scalar}`` and
        ``{block prefix ending in '.': vector}``; every entry exactly once (else an error)."""
        values = {}
        for key, v in parts.items():
            if key.endswith("."):
                names = self.names_with(key, strip=False)
                v = ca.SX(v) if not isinstance(v, ca.SX) else v
                if v.numel() != len(names):
                    raise ValueError(f"block {key!r} has {len(names)} entries, got {v.numel()}")
                values.update({n: v[i] for i, n in enumerate(names)})
            else:
                if key not in self._index:
                    raise KeyError(f"no entry {key!r} in this layout")
                values[key] = v
        missing = [n for n in self.names if n not in values]
        if missing or len(values) != len(self.names):
            raise ValueError(f"no value for {', '.join(missing)}")
        return ca.vertcat(*[values[n] for n in self.names])

    @classmethod
    def concat(cls, parts: Iterable[tuple[str, Iterable[str]]]) -> "Layout":
        """Join ``(prefix, names)`` parts into one layout; each part becomes the block ``prefix``."""
        return cls(prefix + n for prefix, names in parts for n in names)
