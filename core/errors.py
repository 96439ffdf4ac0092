"""The one error type for what the user got wrong: a bad file, a bad setting, a bad view."""


class InputError(ValueError):
    """Bad input from the user, with a message that says what is wrong and what to do.

    The command line prints it as one ``error:`` line and exits 2; the app shows it with
    ``st.error`` and keeps every earlier result. Anything else that escapes is a bug.
    """
