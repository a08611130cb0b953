// Login link: /login#token=<token>. The token rides in the fragment, which the browser never
// sends to a server (so it is in no access log and no Referer); it is taken out of the address
// bar and the history at once, exchanged for an HttpOnly session cookie, and the map opens.
const msg = document.getElementById('loginmsg');
const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
const signedOut = new URLSearchParams(location.search).has('signed-out');
history.replaceState(null, '', '/login');

async function login(token) {
  try {
    const r = await fetch('/api/v1/session', {
      method: 'POST', headers: { 'content-type': 'application/json' },
      body: JSON.stringify({ token }), credentials: 'same-origin', cache: 'no-store',
    });
    if (r.ok) { location.replace('/'); return; }
    const e = (await r.json().catch(() => ({}))).error || `HTTP ${r.status}`;
    msg.textContent = `Sign-in refused: ${e}. Ask the crew lead for a new login link.`;
  } catch (e) {
    msg.textContent = `Sign-in failed (${e.message}): is the base station reachable?`;
  }
}

if (m) login(decodeURIComponent(m[1]));
else msg.textContent = (signedOut ? 'Signed out. ' : '') +
  'To sign in, open your login link: `sarmap serve` prints it on the base station console, or the crew lead makes one with `sarmap token`.';
