"""The shared base every layer may use: errors, registries, progress, figures, file output, value checks, config keys."""
