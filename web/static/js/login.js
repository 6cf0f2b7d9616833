// Sign-in for a server started with MONOSHOT_API_TOKEN: keep the token in localStorage (sent as a
// bearer header by the pages' API calls) and in a SameSite=Strict cookie (for page loads and the CSV
// download), check it against the API, then reload the page that asked for it.
// The page's module entry: the code is in pages/login.js.
import { init } from "./pages/login.js";

init();
