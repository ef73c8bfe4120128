"""`python -m cnvae_suite` runs the console script."""
import sys

from cnvae_suite.cli import main

sys.exit(main())
