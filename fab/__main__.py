from fab.cli import main

raise SystemExit(main())
