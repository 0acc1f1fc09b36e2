"""The pythonfmu slave scripts packed into the exported FMUs (one class per file, named as the
FMU's model identifier)."""
