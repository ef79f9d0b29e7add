"""One module per subcommand. Each exposes ``register(subparsers)``; the work lives elsewhere."""
