// The public REST API, with the bearer token the person typed (kept in sessionStorage: this
// tab only, gone when it closes; never in a URL or a cookie).
const API = "/api/v1";
const TOKEN_KEY = "autorl.token";

export class AuthError extends Error {}

export class ApiError extends Error {
  constructor(status, message, code) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export const token = {
  get: () => sessionStorage.getItem(TOKEN_KEY),
  set: (value) => sessionStorage.setItem(TOKEN_KEY, value),
  clear: () => sessionStorage.removeItem(TOKEN_KEY),
};

async function request(path, { method = "GET", body } = {}) {
  const headers = { Accept: "application/json" };
  const t = token.get();
  if (t) headers.Authorization = `Bearer ${t}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let resp;
  try {
    resp = await fetch(API + path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      cache: "no-store",
      credentials: "omit",
    });
  } catch (err) {
    throw new ApiError(0, `the server does not answer (${err.message}); retrying`, "unreachable");
  }
  if (resp.status === 401) {
    throw new AuthError(t ? "the token was refused" : "this server needs a token");
  }
  if (!resp.ok) {
    let detail = resp.statusText;
    let code = "error";
    try {
      const json = await resp.json();
      detail = typeof json.detail === "string" ? json.detail : JSON.stringify(json.detail);
      code = json.code || code;
    } catch {
      // not JSON: keep the status text
    }
    throw new ApiError(resp.status, `${resp.status}: ${detail}`, code);
  }
  return resp;
}

export async function get(path, params) {
  const query = params ? `?${new URLSearchParams(params)}` : "";
  return (await request(path + query)).json();
}

export async function post(path, body = {}) {
  return (await request(path, { method: "POST", body })).json();
}

export async function blob(path) {
  return (await request(path)).blob();
}

// Every page of a paged list (studies, trials), `limit` at a time.
export async function all(path, key, params = {}, limit = 1000) {
  const out = [];
  for (let offset = 0; ; offset += limit) {
    const page = await get(path, { ...params, offset, limit });
    out.push(...page[key]);
    if (out.length >= page.total || page[key].length === 0) return out;
  }
}
