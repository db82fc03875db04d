import sys

from sasse.cli import main

sys.exit(main())
