"""The host link: messages, codec, server (in-process or the request front), client."""
