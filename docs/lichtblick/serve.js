// static server with HTTP Range + CORS, for the remote-file data source
const http=require('http'),fs=require('fs'),path=require('path');
const root=process.argv[2], port=+process.argv[3];
const types={'.html':'text/html','.js':'application/javascript','.wasm':'application/wasm','.png':'image/png','.ttf':'font/ttf','.css':'text/css','.json':'application/json','.svg':'image/svg+xml','.ico':'image/x-icon'};
http.createServer((req,res)=>{
  let p=decodeURIComponent(new URL(req.url,'http://x').pathname); if(p.endsWith('/'))p+='index.html';
  const f=path.join(root,p);
  fs.stat(f,(e,st)=>{
    const h={'Access-Control-Allow-Origin':'*','Access-Control-Allow-Headers':'*','Access-Control-Expose-Headers':'*','Accept-Ranges':'bytes','Content-Type':types[path.extname(f)]||'application/octet-stream'};
    if(req.method==='OPTIONS'){res.writeHead(204,h);return res.end();}
    if(e||!st.isFile()){res.writeHead(404,h);return res.end();}
    const r=req.headers.range; let s=0,en=st.size-1,code=200;
    if(r){const m=/bytes=(\d*)-(\d*)/.exec(r); if(m[1])s=+m[1]; if(m[2])en=Math.min(+m[2],st.size-1); if(!m[1]&&m[2]){s=st.size-+m[2];en=st.size-1;} code=206; h['Content-Range']=`bytes ${s}-${en}/${st.size}`;}
    h['Content-Length']=en-s+1; res.writeHead(code,h);
    if(req.method==='HEAD')return res.end();
    fs.createReadStream(f,{start:s,end:en}).pipe(res);
  });
}).listen(port,'127.0.0.1',()=>console.log('serving',root,port));
