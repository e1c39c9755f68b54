"""Name maps of the released networks, one module per architecture (see ``convert.mapping``)."""
