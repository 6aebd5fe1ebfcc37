// ESLint for gazed's front ends (docs/architecture.md, "The front ends' files"); CI runs
// `npm ci` then `npx -- eslint --max-warnings 0`. Two configurations, one per front end.
"use strict";

const js = require("@eslint/js");
const globals = require("globals");

module.exports = [
  // What the checkout holds besides the sources (.gitignore): the virtual environment's
  // packages and what a non-editable `pip install .` builds in the tree.
  { ignores: [".venv/", "build/", "dist/"] },
  js.configs.recommended,
  {
    // The tablet's pages run in Pepper 1.8's old Android WebView: ES5 scripts, no fetch.
    files: ["gazed/service/web/static/tablet/*.js"],
    languageOptions: { ecmaVersion: 5, sourceType: "script", globals: globals.browser },
    rules: {
      "no-restricted-globals": [
        "error",
        { name: "fetch", message: "Pepper 1.8's WebView has no fetch: use XMLHttpRequest." },
      ],
      // gazedPress is called by the button's onclick (button.html), which ESLint cannot see.
      "no-unused-vars": ["error", { varsIgnorePattern: "^gazedPress$" }],
    },
  },
  {
    // The console runs in the experimenter's current browser; its script is written in ES5
    // syntax today (raise this when it uses newer syntax).
    files: ["gazed/service/web/static/console/*.js"],
    languageOptions: { ecmaVersion: 5, sourceType: "script", globals: globals.browser },
  },
  {
    files: ["eslint.config.js"],
    languageOptions: { sourceType: "commonjs", globals: globals.node },
  },
];
