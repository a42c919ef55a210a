"""placeholder"""


def register(sub, common):
    return {}
