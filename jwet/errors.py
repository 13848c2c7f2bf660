"""Error codes: int32 bit fields in the state of every layer, read by the host."""


def describe_bits(code: int, names: dict) -> str:
    """'ok' for 0, else the names of the bits set in ``code``, joined by '; '."""
    code = int(code)
    if code == 0:
        return "ok"
    return "; ".join(name for bit, name in names.items() if code & bit)
