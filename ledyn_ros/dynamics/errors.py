"""Exception types of the dynamics core. Each says what was wrong and where."""
from __future__ import annotations


class LedynError(ValueError):
    """Base class of every error this package raises on bad input."""


class ModelError(LedynError):
    """A robot model (YAML or URDF) that cannot be used.

    ``source`` is the file (or ``"<dict>"``), ``link`` the link or joint concerned (or None),
    ``field`` the offending key (or None). The message names all three that are known.
    """

    def __init__(self, message: str, *, source: str | None = None, link: str | None = None,
                 field: str | None = None):
        self.source = source
        self.link = link
        self.field = field
        where = []
        if source:
            where.append(str(source))
        if link:
            where.append(f"link '{link}'")
        if field:
            where.append(f"field '{field}'")
        super().__init__(f"{': '.join(where)}: {message}" if where else message)


class PayloadError(LedynError):
    """A payload that is not a physical rigid body (negative mass, non-finite, bad inertia...)."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(f"payload {field}: {message}" if field else f"payload: {message}")

    @property
    def reason(self) -> str:
        """The rejection reason the node counts it under (``conversions.Reason``'s value) and the
        offline analysis too: payload_mass, payload_non_finite, payload_model or payload_inertia."""
        return {"mass": "payload_mass", "com": "payload_non_finite",
                "payload_model": "payload_model"}.get(self.field, "payload_inertia")


class StateError(LedynError):
    """Joint positions/velocities/accelerations of the wrong shape or with NaN/inf."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class ModelWarning(UserWarning):
    """A robot model loaded, with something worth knowing (folded joints, a part admitted
    although its own inertia is not physical...). The same text is in ``model.warnings``."""
