"""The project's error hierarchy, one branch per stage of the lifecycle (after python-can)."""


class TtbotError(Exception):
    """Base of every error ttbot raises on purpose."""


class SchemaError(TtbotError):
    """A value does not fit its declared type or range.

    `path` is the dotted key path, `expected` what the schema wants, `found` what was there.
    """

    def __init__(self, path: str, expected: str, found: object) -> None:
        self.path = path
        self.expected = expected
        self.found = found
        super().__init__(f"{path or '<root>'}: expected {expected}, found {_show(found)}")


class ConfigError(TtbotError):
    """Bad configuration: one line naming the file, the key path, expected and found."""

    def __init__(self, source: str, path: str, expected: str, found: object) -> None:
        self.source = source
        self.path = path
        self.expected = expected
        self.found = found
        super().__init__(f"{source}: {path or '<root>'}: expected {expected}, found {_show(found)}")


class DeviceError(TtbotError):
    """A camera, CAN bus or drive cannot be opened or stops answering."""


class PlanningRefusal(TtbotError):
    """A plan cannot be made (out of reach, cannot clear the net, too late); `reason` says why."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class Described(str):
    """A found value told in words ("a folder", "no such file"): shown as it is, whole, not quoted."""

    def __repr__(self) -> str:
        return str(self)


def _show(value: object) -> str:
    text = repr(value)
    if isinstance(value, Described):
        return text  # our own words (a path, a reason): whole
    return text if len(text) <= 80 else text[:77] + "..."
