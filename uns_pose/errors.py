"""The one exception type the library raises for bad input.

Every message is a single line that names the offending file, sequence or value and says what was
expected, so the CLI can print it verbatim and a pipeline can record it per video and go on.
"""


class UnsPoseError(ValueError):
    """Bad input: a file, sequence, camera or option that the pipeline cannot use."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
