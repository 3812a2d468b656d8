import sys

from stylemotion.cli import main

sys.exit(main())
