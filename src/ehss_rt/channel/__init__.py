"""The host link: messages, codec, server (a thread pair in the service), client."""
