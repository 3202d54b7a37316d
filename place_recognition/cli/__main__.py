"""`python -m place_recognition.cli`: the same as the `place-recognition` command."""
import sys

from place_recognition.cli import main

sys.exit(main())
