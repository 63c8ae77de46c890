"""Small helper programs (``python -m maples_drake.tools.<name>``)."""
