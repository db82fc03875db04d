import sys

from sasse._entry import main

sys.exit(main())
