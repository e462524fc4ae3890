#!/bin/bash
# Reproduce: Lichtblick 1.28.1 (github lichtblick-suite/lichtblick @ 66adecb9, MPL-2.0) web build + headless Chromium screenshot.
# How docs/export-mcap-lichtblick.png was made on rtd's build machine (2 cores, npm registry only; the source from a
# snapshot of github.com/lichtblick-suite/lichtblick at $G). Paths are that machine's; the layout is the one rtd ships.
# serve.js: a static server with HTTP Range + CORS; final.js: load, wait, seek, screenshot (playwright-core, Chromium).
set -euo pipefail
RTD=/work/main/.venv/bin/rtd; PY=/work/main/.venv/bin/python
cd /tmp/fx
# 1. data
$RTD synth /tmp/fx/raw/seq --frames 12 --resolution 640x360 --seed 2
$RTD ingest /tmp/fx/raw/seq/seq --out /tmp/fx/data/sequences/seq
mkdir -p fp && $PY -c "
import pandas as pd, numpy as np
for _,r in pd.read_parquet('/tmp/fx/raw/seq/truth.parquet').iterrows():
    np.savetxt(f'/tmp/fx/fp/{int(r.frame_index):06d}.txt', np.asarray(r.T_cam_base,float).reshape(4,4))"
$RTD import-poses fp data/sequences/seq --format foundationpose --name truth
$RTD reference data/sequences/seq --jobs 1
$RTD export mcap data/sequences/seq /tmp/fx/out.mcap --track truth
# 2. source (the mirror lacks 3 LFS-ish blobs: two demo .bag fixtures and an .afdesign icon; skip them)
G=/work/.mirror/lichtblick-suite+lichtblick/repo
mkdir -p lb && git --git-dir=$G ls-tree -r --name-only HEAD | grep -v -E 'demo-shuffled.bag|BagIcon.afdesign' > paths.txt
git --git-dir=$G archive HEAD $(cat paths.txt) | tar -x -C lb
cd lb
# 3. install: 5 lockfile versions are missing from the reachable npm registry -> pin to available ones
python3 - <<'PY'
import json
p=json.load(open('package.json'))
p['resolutions'].update({"@lichtblick/eslint-plugin":"1.0.4","@lichtblick/rosbag2-web":"1.0.0","@lichtblick/rosbag2":"1.0.0","@lichtblick/tsconfig":"1.0.0","flatbuffers_reflection":"0.0.7"})
json.dump(p,open('package.json','w'),indent=2)
PY
mkdir -p /tmp/fx/bin && corepack enable --install-directory /tmp/fx/bin
export PATH=/tmp/fx/bin:$PATH COREPACK_NPM_REGISTRY=https://registry.npmjs.org COREPACK_ENABLE_DOWNLOAD_PROMPT=0 \
  ELECTRON_SKIP_BINARY_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 PUPPETEER_SKIP_DOWNLOAD=1 HUSKY=0 \
  YARN_ENABLE_IMMUTABLE_INSTALLS=0 YARN_NPM_REGISTRY_SERVER=https://registry.npmjs.org TS_NODE_TRANSPILE_ONLY=1
yarn install --mode=skip-build
# tsconfig 1.0.0 + TypeScript 6: silence TS5107/TS5011
sed -i 's|"moduleResolution": "node",|"moduleResolution": "node",\n    "ignoreDeprecations": "6.0",\n    "rootDir": "${configDir}",|' node_modules/@lichtblick/tsconfig/base.json
# drop the type checker (ForkTsCheckerWebpackPlugin) from the webpack config: slow on 2 cores, and fails on the pinned packages
python3 - <<'PY'
s=open('packages/suite-base/webpack.ts').read()
i=s.index('      new ForkTsCheckerWebpackPlugin({'); j=s.index('      }),\n    ],\n    node:',i)
open('packages/suite-base/webpack.ts','w').write(s[:i]+s[j+len('      }),\n'):])
PY
yarn web:build:dev            # ~90 s; output web/.webpack
cd /tmp/fx
# 4. site: layout injected through the self-hosting hook LICHTBLICK_SUITE_DEFAULT_LAYOUT in index.html
rm -rf site && cp -r lb/web/.webpack site && cp out.mcap site/
python3 - <<'PY'
import json
s=open('/tmp/fx/lb/web/.webpack/index.html').read(); ph='[/*LICHTBLICK_SUITE_DEFAULT_LAYOUT_PLACEHOLDER*/][0]'
open('/tmp/fx/site/index.html','w').write(s.replace(ph,'['+json.dumps(json.load(open('/work/main/robotrack_data/export/foxglove_layout.json')))+'][0]'))
PY
HERE=$(dirname "$(readlink -f "$0")")
node "$HERE/serve.js" /tmp/fx/site 8765 & SRV=$!    # static server with HTTP Range + CORS
sleep 1
# 5. screenshots: playwright-core from lb/node_modules driving /usr/bin/chromium (SwiftShader WebGL), seek to 60 %
node "$HERE/final.js" /work/main/docs/export-mcap-lichtblick.png '' 0.6
kill $SRV
