from furfit._cli import main

raise SystemExit(main())
