"""What crosses Zenoh: key expressions, the wire format, the message builders, sessions."""
